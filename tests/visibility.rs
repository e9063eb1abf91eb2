//! The ray-cast visibility rule against the renderer on real frames: along the expert's path
//! through bundled valid_seen scenes, an object the rays call visible shows in the frame's
//! instance mask, and the objects the expert interacts with are visible to the rays when it does.

use envs::alfred::expert_actions;
use envs::render::FIRST_OBJECT;
use envs::sim::view::within_reach;
use envs::sim::Visibility;
use envs::Env;
use integration_tests::{simulator_with, valid_seen};

#[test]
fn ray_visible_objects_appear_in_the_instance_mask() {
    let mut sim = simulator_with(Visibility::Rays);
    let (mut visible, mut in_mask, mut targets) = (0usize, 0usize, 0usize);
    // The other way round: objects with a pixel within reach (the renderer's rule) that the
    // rays also see.
    let (mut pixel_in_reach, mut pixel_and_ray) = (0usize, 0usize);
    let mut misses = Vec::new();
    for t in valid_seen().iter().take(40) {
        sim.reset_trajectory(t).unwrap();
        for (k, a) in expert_actions(t).unwrap().into_iter().enumerate() {
            let world = sim.world_state().unwrap();
            let obs = sim.observe().unwrap();
            let mut shown = vec![false; obs.instances.len()];
            for &i in &obs.frame.instance {
                if let Some(s) = shown.get_mut(i as usize) {
                    *s = true;
                }
            }
            let by_pixel = within_reach(&obs.frame, &obs.camera, world.objects.len());
            for (j, o) in world.objects.iter().enumerate() {
                if by_pixel[j] && !o.is_sliced && !world.inventory.contains(&o.id) {
                    pixel_in_reach += 1;
                    pixel_and_ray += usize::from(o.visible);
                }
                if !o.visible {
                    continue;
                }
                visible += 1;
                // The observation's instance table lists the scene's objects in the same order.
                assert_eq!(
                    obs.instances[FIRST_OBJECT as usize + j].object.as_ref(),
                    Some(&o.id)
                );
                if shown[FIRST_OBJECT as usize + j] {
                    in_mask += 1;
                } else {
                    misses.push(format!("{} step {k}: {}", t.task, o.id.as_str()));
                }
            }
            if let Some(target) = a.target() {
                targets += 1;
                let o = world.objects.iter().find(|o| &o.id == target).unwrap();
                // Puts name the receptacle; every expert target is visible before its action.
                assert!(
                    o.visible,
                    "{} step {k}: {} not ray-visible",
                    t.task,
                    target.as_str()
                );
            }
            let outcome = sim.step(&a).unwrap();
            assert!(
                outcome.failure.is_none(),
                "{} step {k}: {:?}",
                t.task,
                outcome.failure
            );
        }
    }
    assert!(targets >= 80, "only {targets} interactions checked");
    // Measured 2026-12-16 (BENCHMARKS.md, "Visibility: rays against the renderer"): 90.6% and
    // 96.8%. They differ by design: rays pass under table and desk tops (the renderer draws
    // full boxes, so drawers under a desk have no pixel) and through the guessed boxes of the
    // target's neighbours and of furniture over its receptacle.
    let rate = in_mask as f64 / visible as f64;
    let back = pixel_and_ray as f64 / pixel_in_reach as f64;
    eprintln!(
        "{in_mask} of {visible} ray-visible objects in the mask ({rate:.4}); {pixel_and_ray} of \
         {pixel_in_reach} objects with a pixel in reach ray-visible ({back:.4}); {targets} targets"
    );
    assert!(
        back >= 0.95,
        "{pixel_and_ray} of {pixel_in_reach} objects with a pixel in reach are ray-visible"
    );
    assert!(
        rate >= 0.88,
        "{in_mask} of {visible} ray-visible objects show in the mask; first misses: {:?}",
        &misses[..misses.len().min(10)]
    );
}
