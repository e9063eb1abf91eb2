//! The controller in the built-in simulator: exploring for a class the start frame does not
//! show, and acting only on what it observed.

use std::collections::HashSet;
use std::sync::Arc;

use agent::controller::{mask, Body};
use agent::data::{default_dir, default_trajectories, StaticData};
use envs::alfred::{episodes, read_records, Limits, PlanStep};
use envs::{Env, Simulator};

#[allow(clippy::unwrap_used)]
fn start(task_part: &str) -> (Simulator, envs::alfred::Episode) {
    let statics = StaticData::load(&default_dir()).unwrap();
    let records = read_records(&default_trajectories()).unwrap();
    let t = records
        .iter()
        .map(|r| r.parse().unwrap())
        .find(|t| t.task.contains(task_part))
        .unwrap();
    let episode = episodes(&[Arc::new(t)], None).remove(0);
    let mut sim = Simulator::new(statics.layouts, statics.constants);
    sim.reset(&episode).unwrap();
    (sim, episode)
}

#[test]
#[allow(clippy::unwrap_used)]
fn exploration_finds_a_class_the_start_frame_does_not_show() {
    // This episode starts facing a wall: the first frame shows nothing but wall.
    let (mut sim, _) = start("look_at_obj_in_light-Pillow-None-DeskLamp-302");
    let first = sim.observe().unwrap();
    assert!(
        mask::class_instances(&first, "Bed").is_empty(),
        "no bed pixel at the start"
    );
    let mut body = Body::new(&mut sim, (), Limits::default()).unwrap();
    assert!(!body.map.has_seen("bed"));
    assert!(
        !body.map.frontiers().is_empty(),
        "unknown space borders the start"
    );
    let r = body.navigate("Bed", &HashSet::new()).unwrap();
    assert_eq!(r, Ok(()));
    assert!(body.map.has_seen("bed"));
    assert!(
        !mask::class_mask(&body.obs, "Bed").is_empty(),
        "the bed is in view at the end"
    );
    // Paths run on observed floor only; the cells whose obstacle points are all at their margin
    // count as free until the third bump (two bumps here).
    let bumps = body.log.iter().filter(|l| l.failure.is_some()).count();
    assert!(bumps < 3, "{:?}", body.log);
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_pickup_resolves_the_mask_to_the_object_in_view() {
    let (mut sim, _) = start("look_at_obj_in_light-AlarmClock-None-DeskLamp-323");
    let mut body = Body::new(&mut sim, (), Limits::default()).unwrap();
    let step = |a: &str, o: &str| PlanStep::parse(&format!("{a} {o}")).unwrap();
    assert_eq!(
        body.execute(&step("Navigation", "Dresser")).unwrap(),
        Ok(())
    );
    assert_eq!(
        body.execute(&step("PickupObject", "AlarmClock")).unwrap(),
        Ok(())
    );
    let state = body.env().world_state().unwrap();
    assert_eq!(state.inventory.len(), 1, "something is in hand");
    assert_eq!(state.inventory[0].object_type(), "AlarmClock");
    // A step naming a class that is not in the scene fails as data, within the budget.
    let r = body.execute(&step("Navigation", "Television")).unwrap();
    assert!(r.is_err());
    assert!(body.budget.steps <= 1000);
}

/// The oracle loop on one episode: its result and step records.
#[allow(clippy::unwrap_used)]
fn oracle(
    task_part: &str,
) -> (
    envs::alfred::Trajectory,
    agent::episode::EpisodeResult,
    Vec<agent::episode::HighLevelRecord>,
) {
    let (mut sim, episode) = start(task_part);
    let statics = StaticData::load(&default_dir()).unwrap();
    let (result, log) = agent::episode::run_episode(
        &mut sim,
        &episode,
        &statics.constants,
        &agent::episode::Planner::Oracle,
        &agent::episode::LoopOptions::default(),
    )
    .unwrap();
    ((*episode.trajectory).clone(), result, log)
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_pickup_looks_in_the_other_cabinets_when_the_opened_one_is_empty() {
    let (t, result, log) = oracle("pick_and_place_simple-Cloth-None-BathtubBasin-405");
    // Where the cloth is, from the data: the cabinet the expert opens before picking it up.
    let expert_cabinet = t
        .plan
        .as_ref()
        .unwrap()
        .low_actions
        .iter()
        .find(|l| l.api_action.action == "OpenObject")
        .and_then(|l| l.api_action.object_id.clone())
        .unwrap();
    let opened: Vec<String> = log
        .iter()
        .flat_map(|r| &r.actions)
        .filter_map(|a| match &a.action {
            envs::Action::Open(id) if a.failure.is_none() => Some(id.0.clone()),
            _ => None,
        })
        .collect();
    // The plan's "OpenObject cabinet" opens another cabinet first (the scenario this covers).
    assert_ne!(opened.first(), Some(&expert_cabinet), "{opened:?}");
    assert!(opened.contains(&expert_cabinet), "{opened:?}");
    let pickup = log.iter().find(|r| r.step == "PickupObject cloth").unwrap();
    assert_eq!(pickup.failure, None);
    assert!(result.success, "{}", result.ended_because);
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_navigation_target_never_seen_is_passed_over() {
    // The stove burner lies under the pan the next step picks up: never in view.
    let (_, result, log) = oracle("pick_cool_then_place_in_recep-Pan-None-DiningTable-7");
    let nav = &log[0];
    assert_eq!(nav.step, "Navigation stoveburner");
    assert_eq!(
        nav.failure.as_deref(),
        Some("no reachable stoveburner was found")
    );
    assert_eq!(log[1].step, "PickupObject pan");
    assert_eq!(log[1].failure, None);
    assert!(result.success, "{}", result.ended_because);
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_wash_uses_the_faucet_of_the_sink_it_put_into() {
    // FloorPlan410 has two sinks; the data names only the faucet of the one at x = -1.42. The
    // agent washes in the sink it finds (x = -2.94), whose faucet the scene adds.
    let (_, result, log) =
        oracle("pick_clean_then_place_in_recep-SoapBar-None-Toilet-410/trial_T20190906_201148");
    let acted = |step: &str| -> Vec<String> {
        log.iter()
            .filter(|r| r.step == step)
            .flat_map(|r| &r.actions)
            .filter(|a| a.failure.is_none())
            .filter_map(|a| a.action.target().map(|id| id.0.clone()))
            .collect()
    };
    assert_eq!(
        acted("PutObject soapbar sink"),
        ["Sink|-02.94|+00.84|+01.78|SinkBasin"]
    );
    assert_eq!(
        acted("ToggleObjectOn faucet"),
        ["Faucet|-02.94|+01.00|+01.78"]
    );
    assert!(result.success, "{}", result.ended_because);
}

#[test]
#[allow(clippy::unwrap_used)]
fn what_was_put_into_a_basin_inside_its_counter_is_picked_up_again() {
    // The bathroom sink's basin top lies inside the box of the furniture around it: the soap
    // bar put into it rests on that box's top, where the frame shows it, and the pickup after
    // washing takes it (it was hidden in that box before, and the pickup failed).
    let (_, result, log) = oracle("pick_clean_then_place_in_recep-SoapBar-None-BathtubBasin-413");
    let pickups: Vec<_> = log
        .iter()
        .filter(|r| r.step == "PickupObject soapbar")
        .collect();
    assert_eq!(pickups.len(), 2, "one before washing, one after");
    assert!(pickups.iter().all(|r| r.failure.is_none()));
    assert!(result.success, "{}", result.ended_because);
}

#[test]
#[allow(clippy::unwrap_used)]
fn the_second_object_of_a_pair_goes_into_the_same_receptacle() {
    // Two shelves of one unit, at 1.32 m and 1.62 m: the second key chain's put sees the upper
    // shelf first; it goes back to where it put the first one, as the goal wants both in one.
    let (_, result, log) =
        oracle("pick_two_obj_and_place-KeyChain-None-Shelf-207/trial_T20190909_131701");
    let puts: Vec<String> = log
        .iter()
        .filter(|r| r.step == "PutObject keychain shelf")
        .flat_map(|r| &r.actions)
        .filter(|a| a.failure.is_none())
        .filter_map(|a| a.action.target().map(|id| id.0.clone()))
        .collect();
    assert_eq!(
        puts,
        ["Shelf|-01.83|+01.32|-01.61", "Shelf|-01.83|+01.32|-01.61"]
    );
    assert!(result.success, "{}", result.ended_because);
}

/// The expert's frames of one trajectory, with the pose each was seen from.
#[allow(clippy::unwrap_used)]
fn expert_frames(task_part: &str) -> Vec<envs::Observation> {
    let (mut sim, episode) = start(task_part);
    let mut frames = vec![sim.observe().unwrap()];
    for a in envs::alfred::expert_actions(&episode.trajectory).unwrap() {
        if sim.step(&a).unwrap().failure.is_none() {
            frames.push(sim.observe().unwrap());
        }
    }
    frames
}

#[test]
#[allow(clippy::unwrap_used)]
fn an_object_the_map_sampling_misses_is_still_filed() {
    use agent::controller::map::KnownMap;
    // A real frame of the credit card, with the card's pixels on the map's every-third-pixel
    // grid (rows and columns 1, 4, 7, …) handed to the pixel beside them: what is left of the
    // card lies between the samples, as a card a few pixels high does. It is filed all the same.
    let frames = expert_frames("pick_and_place_simple-CreditCard-None-Drawer-227");
    let mut o = frames
        .into_iter()
        .find(|o| !mask::class_instances(o, "CreditCard").is_empty())
        .unwrap();
    let k = o
        .instances
        .iter()
        .position(|i| i.class == "CreditCard")
        .unwrap() as u32;
    let w = o.frame.width;
    for i in 0..o.frame.instance.len() {
        if o.frame.instance[i] == k && (i / w) % 3 == 1 && (i % w) % 3 == 1 {
            o.frame.instance[i] = o.frame.instance[i - 1];
        }
    }
    assert!(o.frame.instance.contains(&k), "some of the card is left");
    let mut map = KnownMap::default();
    map.update(&o);
    assert!(map.objects_of("creditcard").len() == 1);
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_pickup_after_a_put_takes_the_receptacle_put_into() {
    // Two pots stand in this fridge. The sponge goes into one of them; the pot picked up next
    // is that one, not the other (the goal wants the sponge in the pot in the sink).
    let (mut sim, _) = start("pick_and_place_with_movable_recep-DishSponge-Pot-SinkBasin-1");
    let state = sim.world_state().unwrap();
    let pots_in_fridge = state
        .objects
        .iter()
        .filter(|o| o.object_type == "Pot")
        .filter(|o| {
            o.parent_receptacles
                .iter()
                .any(|p| p.0.starts_with("Fridge"))
        })
        .count();
    assert_eq!(pots_in_fridge, 2);
    let mut body = Body::new(&mut sim, (), Limits::default()).unwrap();
    // The steps of the loop's search for the pot (annotation 1): the pot is looked for at the
    // basin and the counter before the fridge, and the sponge goes in from where the agent
    // stands then, where the other pot shows larger.
    for (step, must) in [
        ("Navigation sinkbasin", true),
        ("PickupObject dishsponge", true),
        ("Navigation pot", false),
        ("PutObject dishsponge pot", false),
        ("Navigation sinkbasin", true),
        ("PutObject dishsponge pot", false),
        ("Navigation countertop", true),
        ("PutObject dishsponge pot", false),
        ("Navigation fridge", true),
        ("OpenObject fridge", true),
        ("PutObject dishsponge pot", true),
        ("PickupObject pot", true),
    ] {
        let s = envs::alfred::PlanStep::parse(step).unwrap();
        let done = body.execute(&s).unwrap();
        assert!(!must || done.is_ok(), "{step}: {done:?}");
    }
    let last = |kind: fn(&envs::Action) -> Option<&envs::ObjectId>| {
        body.log
            .iter()
            .filter(|l| l.failure.is_none())
            .filter_map(|l| kind(&l.action))
            .last()
            .cloned()
            .unwrap()
    };
    let put = last(|a| match a {
        envs::Action::Put(id) => Some(id),
        _ => None,
    });
    let picked = last(|a| match a {
        envs::Action::Pickup(id) => Some(id),
        _ => None,
    });
    assert!(put.0.starts_with("Pot|"), "{put:?}");
    assert_eq!(picked, put);
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_pickup_never_seen_surveys_the_receptacle_the_plan_led_to() {
    // The egg lies on the dining table at a diagonal from where the Navigation ends (48° off
    // one heading, 41° off the next): no 90° turn there shows it.
    let (mut sim, _) = start("pick_cool_then_place_in_recep-Egg-None-Microwave-24");
    let mut body = Body::new(&mut sim, (), Limits::default()).unwrap();
    let step = |a: &str, o: &str| PlanStep::parse(&format!("{a} {o}")).unwrap();
    assert_eq!(
        body.execute(&step("Navigation", "diningtable")).unwrap(),
        Ok(())
    );
    assert!(!body.map.has_seen("egg"), "no frame so far shows the egg");
    let survey_start = body.log.len();
    assert_eq!(body.execute(&step("PickupObject", "egg")).unwrap(), Ok(()));
    let state = body.env().world_state().unwrap();
    assert_eq!(state.inventory[0].object_type(), "Egg");
    // It walked (the survey), not only tilted where it stood.
    assert!(body.log[survey_start..]
        .iter()
        .any(|l| l.action == envs::Action::MoveAhead && l.failure.is_none()));
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_put_refused_by_a_closed_receptacle_opens_it_and_puts() {
    let (_, result, log) = oracle("pick_clean_then_place_in_recep-LettuceSliced-None-Fridge-19/");
    let put = log
        .iter()
        .find(|r| r.step == "PutObject butterknife cabinet")
        .unwrap();
    // The cabinet the plan's OpenObject opened is not the one in view for the put: the put is
    // refused as closed, that cabinet is opened, and the put goes into it.
    let actions = &put.actions;
    let refused = actions
        .iter()
        .position(|a| {
            matches!(
                a.failure,
                Some(envs::ActionFailure::ReceptacleClosed { .. })
            )
        })
        .unwrap();
    let envs::Action::Put(drawer) = &actions[refused].action else {
        panic!("{:?}", actions[refused]);
    };
    assert_eq!(
        actions[refused + 1].action,
        envs::Action::Open(drawer.clone())
    );
    assert_eq!(
        actions[refused + 2].action,
        envs::Action::Put(drawer.clone())
    );
    assert_eq!(actions[refused + 2].failure, None);
    assert_eq!(put.failure, None);
    assert!(result.success, "{}", result.ended_because);
}

/// The objects the successful actions of `step`'s records acted on, in order.
fn targets_of(log: &[agent::episode::HighLevelRecord], step: &str) -> Vec<String> {
    log.iter()
        .filter(|r| r.step == step)
        .flat_map(|r| &r.actions)
        .filter(|a| a.failure.is_none())
        .filter_map(|a| a.action.target().map(|id| id.0.clone()))
        .collect()
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_slice_of_an_object_this_agent_put_away_slices_that_one() {
    // The apple goes into the pot, then "Navigation apple, SliceObject apple": the expert
    // slices the apple in the pot, not another apple on another counter.
    let (_, result, log) =
        oracle("pick_and_place_with_movable_recep-AppleSliced-Pot-CounterTop-4/");
    let picked = targets_of(&log, "PickupObject apple");
    assert_eq!(targets_of(&log, "SliceObject apple"), picked);
    assert!(result.success, "{}", result.ended_because);
    // The lettuce goes into the fridge; the fridge is opened again from elsewhere, where the
    // lettuce inside does not show: the slice walks back to where it was put from.
    let (_, result, log) = oracle("pick_two_obj_and_place-LettuceSliced-None-Fridge-1/");
    let picked = targets_of(&log, "PickupObject lettuce");
    let sliced = targets_of(&log, "SliceObject lettuce");
    assert_eq!(sliced.len(), 2);
    assert_eq!(
        sliced, picked,
        "each slice is of the lettuce put into the fridge"
    );
    assert!(result.success, "{}", result.ended_because);
}

#[test]
#[allow(clippy::unwrap_used)]
fn with_nothing_left_to_explore_the_body_steps_where_the_map_cannot_rule_it_out() {
    // The start faces a wall in a corridor whose floor no look-around shows; the way out
    // passes a doorway with an obstacle point at its edge. Stepping into the cells the map
    // cannot rule out finds the way to the counter 3 m off.
    let (_, result, log) = oracle("pick_and_place_simple-SprayBottle-None-Toilet-422/");
    assert!(result.success, "{}", result.ended_because);
    assert_eq!(targets_of(&log, "PickupObject spraybottle").len(), 1);
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_refusal_out_of_reach_walks_to_the_best_pose_for_that_object() {
    // The drawer under the counter in front shows no pixel; the one in view is 3 m off and
    // refused as out of reach. The pose search on the map walks to where that drawer is in
    // view and in reach, and the spatulas go into it.
    let (_, result, log) = oracle("pick_two_obj_and_place-Spatula-None-Drawer-13/");
    assert!(result.success, "{}", result.ended_because);
    let opened = targets_of(&log, "OpenObject drawer");
    assert_eq!(opened.len(), 2);
    assert_eq!(opened[0], opened[1], "both spatulas go into one drawer");
}

#[test]
#[allow(clippy::unwrap_used)]
fn what_this_agent_put_away_is_taken_back_where_it_put_it_though_no_pixel_shows() {
    // The tomato put deep into the fridge shows no pixel when the fridge is opened again:
    // the pickup takes it from where it was put from, not the other tomato on the counter.
    let (_, result, log) = oracle("pick_cool_then_place_in_recep-Tomato-None-GarbageCan-6/");
    let picked = targets_of(&log, "PickupObject tomato");
    assert_eq!(picked.len(), 2);
    assert_eq!(
        picked[0], picked[1],
        "the cooled tomato is the one taken back"
    );
    assert!(result.success, "{}", result.ended_because);
    // The knife put into the mug hides the mug: the pickup takes the mug it went into.
    let (_, result, log) = oracle("pick_and_place_with_movable_recep-Knife-Mug-DiningTable-27/");
    assert_eq!(
        targets_of(&log, "PickupObject mug"),
        targets_of(&log, "PutObject knife mug")
    );
    assert!(result.success, "{}", result.ended_because);
}

#[test]
#[allow(clippy::unwrap_used)]
fn a_pickup_of_a_class_no_frame_showed_walks_on_without_sweeping_the_horizons() {
    // The plate lies on the far counter; the counter reached first shows none, nor did any
    // frame on the way. Tilting through the horizons here cannot show it (every frame so far
    // looked this way): the pickup surveys and walks on, its first action no tilt.
    let (_, result, log) = oracle("pick_cool_then_place_in_recep-Plate-None-CounterTop-1/");
    assert!(result.success, "{}", result.ended_because);
    let pickup = log.iter().find(|r| r.step == "PickupObject plate").unwrap();
    let tilts_before_moving = pickup
        .actions
        .iter()
        .take_while(|a| matches!(a.action, envs::Action::LookUp | envs::Action::LookDown))
        .count();
    assert_eq!(tilts_before_moving, 0, "{:?}", pickup.actions);
}
