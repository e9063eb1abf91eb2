//! `train --sample`: trajectories stratified by task type, where `--limit` takes the file's
//! first N (the file is sorted by type).

use std::collections::BTreeMap;

use envs::alfred::{read_records, Record};
use planner::data::inputs::select;

#[allow(clippy::unwrap_used)]
fn types(records: &[Record]) -> BTreeMap<String, usize> {
    let mut by_type = BTreeMap::new();
    for r in records {
        *by_type
            .entry(r.parse().unwrap().task_type.unwrap_or_default())
            .or_insert(0) += 1;
    }
    by_type
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_sample_spreads_over_every_task_type_and_the_first_n_do_not() {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/alfred/valid_seen.jsonl.gz"
    );
    let records = read_records(path.as_ref()).unwrap();
    assert_eq!(records.len(), 251);
    // The bundled file's 251 trajectories by type: 46, 38, 37, 34, 34, 33, 29. Shares of 14:
    // 2.57, 2.12, 2.06, 1.90, 1.90, 1.84, 1.62; floors 10, and the four largest remainders
    // (1.90, 1.90, 1.84, 1.62) get one more: two of each type.
    let drawn = select(records.clone(), None, Some((14, 0))).unwrap();
    let by_type = types(&drawn);
    assert_eq!(by_type.len(), 7, "{by_type:?}");
    assert!(by_type.values().all(|&n| n == 2), "{by_type:?}");
    // The draw is the seed's: the same again, another with another seed.
    let again = select(records.clone(), None, Some((14, 0))).unwrap();
    let items = |rs: &[Record]| rs.iter().map(|r| r.item.clone()).collect::<Vec<_>>();
    assert_eq!(items(&drawn), items(&again));
    let other = select(records.clone(), None, Some((14, 1))).unwrap();
    assert_ne!(items(&drawn), items(&other));
    // The file's order is kept.
    let lines: Vec<usize> = drawn
        .iter()
        .map(|r| r.item.trim_start_matches("line ").parse().unwrap())
        .collect();
    assert!(lines.windows(2).all(|w| w[0] < w[1]), "{lines:?}");
    // The first 14 are one type; a sample after --limit draws from those only.
    assert_eq!(
        types(&select(records.clone(), Some(14), None).unwrap()).len(),
        1
    );
    let limited = select(records, Some(14), Some((5, 0))).unwrap();
    assert_eq!(limited.len(), 5);
    assert_eq!(types(&limited).len(), 1);
}
