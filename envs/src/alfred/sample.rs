//! A sample stratified by task type, the same draw for episodes (`eval --sample`) and for
//! training trajectories (`train --sample`): each type gets its share of `n` by largest
//! remainder, and within a type the items with the smallest seeded hash of their name are
//! drawn. The items keep their order.

use std::collections::BTreeMap;

/// Which of `items` a sample of `n` keeps: `kind` gives an item's task type, `name` the bytes
/// its place in the draw is hashed from. All of them when `n` is at least their number.
pub fn stratified<T>(
    items: &[T],
    n: usize,
    seed: u64,
    kind: impl Fn(&T) -> String,
    name: impl Fn(&T) -> Vec<u8>,
) -> Vec<bool> {
    let total = items.len();
    if n >= total {
        return vec![true; total];
    }
    let mut by_type: BTreeMap<String, Vec<usize>> = BTreeMap::new();
    for (i, item) in items.iter().enumerate() {
        by_type.entry(kind(item)).or_default().push(i);
    }
    let mut quota: Vec<(String, usize, usize)> = by_type
        .iter()
        .map(|(t, v)| (t.clone(), v.len() * n / total, v.len() * n % total))
        .collect();
    let mut left = n - quota.iter().map(|q| q.1).sum::<usize>();
    // Largest remainders first; ties by name, so the draw is reproducible.
    let mut order: Vec<usize> = (0..quota.len()).collect();
    order.sort_by(|&a, &b| {
        quota[b]
            .2
            .cmp(&quota[a].2)
            .then(quota[a].0.cmp(&quota[b].0))
    });
    for k in order {
        if left == 0 {
            break;
        }
        quota[k].1 += 1;
        left -= 1;
    }
    let mut keep = vec![false; total];
    for (t, q, _) in &quota {
        let mut members = by_type[t].clone();
        members.sort_by_key(|&i| draw(seed, &name(&items[i])));
        for &i in members.iter().take(*q) {
            keep[i] = true;
        }
    }
    keep
}

/// A seeded hash of a name (splitmix64 over FNV): its place in the draw.
fn draw(seed: u64, name: &[u8]) -> u64 {
    let mut fnv = crate::files::Fnv::new();
    fnv.eat(name);
    let mut z = fnv.value() ^ seed.wrapping_mul(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_type_gets_its_share_by_largest_remainder() {
        // 6 of type a, 3 of b, 1 of c; a sample of 5: shares 3, 1.5, 0.5 → 3, then the
        // remainders 0.5 (b) and 0.5 (c) tie and go by name: b gets the last one.
        let items: Vec<(String, usize)> = (0..10)
            .map(|i| {
                (
                    if i < 6 {
                        "a"
                    } else if i < 9 {
                        "b"
                    } else {
                        "c"
                    }
                    .to_string(),
                    i,
                )
            })
            .collect();
        let keep = stratified(
            &items,
            5,
            7,
            |t| t.0.clone(),
            |t| t.1.to_le_bytes().to_vec(),
        );
        let count = |k: &str| {
            items
                .iter()
                .zip(&keep)
                .filter(|(t, &kept)| kept && t.0 == k)
                .count()
        };
        assert_eq!((count("a"), count("b"), count("c")), (3, 2, 0));
        // Another seed draws other members, the same shares.
        let other = stratified(
            &items,
            5,
            8,
            |t| t.0.clone(),
            |t| t.1.to_le_bytes().to_vec(),
        );
        assert_eq!(other.iter().filter(|k| **k).count(), 5);
        assert_eq!(
            stratified(&items, 10, 0, |t| t.0.clone(), |_| vec![]),
            vec![true; 10]
        );
    }
}
