use agent::controller::Body;
use agent::data::{default_dir, default_trajectories, StaticData};
use envs::alfred::{episodes, read_records, Limits};
use envs::{Env, Simulator};
use std::sync::Arc;

fn main() -> anyhow::Result<()> {
    let statics = StaticData::load(&default_dir())?;
    let recs = read_records(&default_trajectories())?;
    let t = Arc::new(recs[0].parse()?);
    let eps = episodes(&[t], None);
    let mut sim = Simulator::new(statics.layouts, statics.constants);
    sim.reset(&eps[0])?;
    let obs = sim.observe()?;
    let mut classes = std::collections::BTreeMap::new();
    for &i in &obs.frame.instance {
        *classes
            .entry(obs.instances[i as usize].class.clone())
            .or_insert(0) += 1;
    }
    println!("{:?} pose {:?}", classes, obs.pose);
    let mut body = Body::new(&mut sim, (), Limits::default())?;
    println!("frontiers {:?}", body.map.frontiers().len());
    for c in [(0, 0)] {
        let _ = c;
    }
    let r = body.navigate("Dresser", &Default::default())?;
    println!(
        "{:?} log {:?}",
        r,
        body.log
            .iter()
            .map(|l| format!("{:?} {:?}", l.action, l.failure))
            .collect::<Vec<_>>()
    );
    println!(
        "frontiers {:?} seen dresser {}",
        body.map.frontiers().len(),
        body.map.has_seen("dresser")
    );
    Ok(())
}
