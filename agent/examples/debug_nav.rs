//! Debug: run the oracle plan of one trajectory step by step; dump the frame after a failure.
use agent::controller::Body;
use agent::data::{default_dir, default_trajectories, StaticData};
use envs::alfred::{episodes, ground_truth_plan, read_records, Limits};
use envs::{Env, Simulator};
use std::sync::Arc;

fn main() -> anyhow::Result<()> {
    let statics = StaticData::load(&default_dir())?;
    let recs = read_records(&default_trajectories())?;
    let which = std::env::args().nth(1).unwrap_or_default();
    let t = Arc::new(
        recs.iter()
            .map(|r| r.parse().unwrap())
            .find(|t: &envs::alfred::Trajectory| t.task.contains(&which))
            .unwrap(),
    );
    let plan = ground_truth_plan(&t, &statics.constants)?;
    let eps = episodes(&[t], None);
    let mut sim = Simulator::new(statics.layouts, statics.constants);
    sim.reset(&eps[0])?;
    let mut body = Body::new(&mut sim, (), Limits::default())?;
    for step in plan.steps() {
        let n = body.log.len();
        let r = body.execute(step)?;
        println!(
            "{step}: {r:?} {:?}",
            body.log[n..]
                .iter()
                .map(|l| format!("{} {}", l.action, l.failure.is_some()))
                .collect::<Vec<_>>()
        );
        if r.is_err() {
            let o = &body.obs;
            println!("pose {:?} seen {:?}", o.pose, body.map.seen_classes());
            let f = std::fs::File::create("/tmp/fail.png")?;
            let mut e = png::Encoder::new(f, o.frame.width as u32, o.frame.height as u32);
            e.set_color(png::ColorType::Rgb);
            e.write_header()?.write_image_data(&o.frame.rgb)?;
            break;
        }
    }
    Ok(())
}
