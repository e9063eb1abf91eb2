//! Tests of Scene-LLM's inference on the bundled checkpoint.

use std::collections::BTreeSet;

use super::decode::{whole_items, ItemCount};
use super::*;

/// A description cut by the token cap loses its unfinished item, not a whole one.
#[test]
fn a_capped_description_ends_on_a_whole_item() {
    assert_eq!(
        whole_items("a mug on the table ahead, near; a fridge on the le"),
        "a mug on the table ahead, near"
    );
    assert_eq!(whole_items("a mug ahead"), "a mug ahead");
}

/// An "I saw" stops before the separator that would open a ninth item, on the bundled
/// tokenizer: what is kept decodes to the first eight items.
#[test]
fn a_description_ends_after_as_many_items_as_training_texts_hold() {
    let (m, _) = bundled();
    let tokenizer = m.model.tokenizer();
    let item = |i: usize| format!("a {} ahead, near", ["mug", "cup", "fridge"][i % 3]);
    let ten: Vec<String> = (0..10).map(item).collect();
    let ids = vocab::encode(tokenizer, &ten.join("; ")).unwrap();
    let ends = super::item_ends(tokenizer);
    let mut count = ItemCount::new(&ends);
    let stop = ids.iter().position(|&t| count.opens_too_many(t)).unwrap();
    let kept = tokenizer.decode(&ids[..stop], true).unwrap();
    let eight = ten[..crate::saw::MAX_OBJECTS].join("; ");
    // The word-level tokenizer decodes with a space between words and marks.
    assert_eq!(kept.replace(" ;", ";").replace(" ,", ","), eight);
}

fn bundled() -> (SceneLlm, Constants) {
    let dir = envs::alfred::default_data_dir();
    let constants = Constants::load(&dir.join("constants.json")).unwrap();
    let planner = SceneLlm::load(&envs::bundled::MODEL.require().unwrap(), &constants).unwrap();
    (planner, constants)
}

#[test]
fn a_beam_search_scores_its_plan_as_teacher_forcing_does() {
    let (m, _) = bundled();
    let description = "a counter top ahead, near; a fridge on the left, far";
    for goal in [
        "Put a washed apple in the fridge.",
        "Put two pencils on the desk.",
        "Slice a tomato and put a slice in the microwave.",
    ] {
        for width in [1, 4] {
            let q = Query::new(&[], description, goal);
            let (plan, score) = m.static_plan(&q, width).unwrap();
            let forced = m.plan_log_prob(&q, &plan).unwrap();
            assert!(forced.is_finite() && forced < 0.0, "{forced}");
            assert!(
                (score - forced).abs() < 1e-3,
                "{goal}, {width}: {score} vs {forced}"
            );
        }
    }
}

#[test]
fn a_static_plan_on_one_cache_equals_asking_step_by_step() {
    let (m, _) = bundled();
    let dim = m.card().feature_dim;
    // Scene tokens of no particular scene (pseudo-random), and none (text-only).
    let mut seed = 11u64;
    let scene: Vec<f32> = (0..24 * dim)
        .map(|_| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            ((seed >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect();
    for (features, goal) in [
        (&scene[..], "Put a washed apple in the fridge."),
        (&[][..], "Examine a CD by the light of a lamp."),
    ] {
        let description = "a fridge ahead, far; a counter top on the left, near";
        let q = Query::new(features, description, goal);
        let plan = m.static_plan(&q, 1).unwrap().0;
        let mut asked: Vec<String> = Vec::new();
        while asked.len() < MAX_PLAN_STEPS {
            let step = m.next_step(&q.after(&asked)).unwrap();
            if step == "Stop" {
                break;
            }
            asked.push(step);
        }
        assert_eq!(plan, asked, "{goal}");
        assert!(!plan.is_empty(), "{goal}");
    }
}

/// A Navigation before a pickup goes where the frames showed the object (through the
/// bowl it sits in), unless the model's place holds one, it walks to the object itself, or
/// the only one seen is at the goal's destination.
#[test]
fn a_pickup_goes_where_the_frames_showed_the_object() {
    use envs::geometry::{Camera, Pose};
    use envs::{Instance, ObjectId, Observation};
    let (_, constants) = bundled();
    let places = places(&constants);
    let column = |classes: &[&str], ids: &[u32]| Observation {
        pose: Pose {
            cell: (0, 0),
            y_m: 0.9,
            heading: 0,
            horizon_deg: 30,
        },
        camera: Camera::new(nalgebra::Point3::new(0.0, 1.5, 0.0), 0.0, 30.0),
        frame: envs::render::Frame {
            width: 1,
            height: ids.len(),
            rgb: vec![0; 3 * ids.len()],
            depth_m: vec![1.0; ids.len()],
            instance: ids.to_vec(),
        },
        instances: classes
            .iter()
            .enumerate()
            .map(|(i, c)| Instance {
                object: (i > 0).then(|| ObjectId(format!("{c}|{i}"))),
                class: c.to_string(),
            })
            .collect(),
    };
    let mut supports = Supports::default();
    supports.frame(
        &column(&["Floor", "Apple", "Bowl", "DiningTable"], &[1, 2, 3]),
        &places,
    );
    supports.frame(
        &column(&["Floor", "Mug", "CoffeeMachine"], &[1, 2]),
        &places,
    );
    let go = |target: &str, object: &str, goal: Option<&str>| {
        place_for_pickup(target, object, goal, &supports)
    };
    assert_eq!(go("countertop", "apple", None), Some("diningtable".into()));
    assert_eq!(go("diningtable", "apple", None), None);
    assert_eq!(go("apple", "apple", None), None);
    assert_eq!(go("countertop", "tomato", None), None, "no tomato was seen");
    assert_eq!(go("countertop", "mug", Some("CoffeeMachine")), None);
    assert_eq!(go("countertop", "mug", None), Some("coffeemachine".into()));
    let mut plan: Vec<String> = [
        "Navigation countertop",
        "PickupObject apple",
        "Navigation countertop",
        "PutObject apple countertop",
    ]
    .map(String::from)
    .to_vec();
    ground_pickups(&mut plan, None, &supports);
    assert_eq!(plan[0], "Navigation diningtable");
    assert_eq!(
        plan[2], "Navigation countertop",
        "a put's place is the goal's"
    );
}

/// Kept to the goal, every step of a plan passes the parse's filter, in static plans, beams
/// and the loop's single steps; free, the decoder leaves it on these goals (the parser
/// reads a floor lamp where the decoder walks to a desk lamp), and turning the constraint
/// off gives the free plans back.
#[test]
fn another_place_is_a_shown_receptacle_not_yet_tried() {
    let (m, _) = bundled();
    let goal = "Put a clean rag in the tub.";
    let description = "a sink ahead, near";
    // A pot and a mug were seen too: a plan walks to one only for it, never to look in it.
    let seen: BTreeSet<String> = [
        "SinkBasin",
        "Sink",
        "CounterTop",
        "Cabinet",
        "Cloth",
        "Pot",
        "Mug",
    ]
    .map(String::from)
    .into();
    let q = Query::new(&[], description, goal).seeing(&seen);
    let ask = |tried: &[&str]| {
        let tried: Vec<String> = tried.iter().map(|t| t.to_string()).collect();
        m.next_navigation(&q, &tried, false).unwrap()
    };
    // Tried at the basin: the sink is that same place, and the cloth, pot and mug are no
    // places.
    let first = ask(&["Navigation sinkbasin"]).unwrap();
    assert!(
        ["Navigation countertop", "Navigation cabinet"].contains(&first.as_str()),
        "{first}"
    );
    let second = ask(&["Navigation sink", first.as_str()]).unwrap();
    assert!(
        ["Navigation countertop", "Navigation cabinet"].contains(&second.as_str()),
        "{second}"
    );
    assert_ne!(first, second);
    // Every shown place tried: none is left, not one the frames never showed.
    assert_eq!(ask(&["Navigation sink", &first, &second]), None);
    // For a thing no frame has shown, the shown places that open come first: the cabinet,
    // where the model alone walks to the counter.
    let hidden = m.next_navigation(&q, &[], true).unwrap();
    assert_eq!(hidden.as_deref(), Some("Navigation cabinet"));
    let free = m.next_navigation(&q, &[], false).unwrap();
    assert_eq!(free.as_deref(), Some("Navigation countertop"));
}

#[test]
fn kept_to_the_goal_every_step_keeps_to_the_parse() {
    let (mut m, _) = bundled();
    let description = "a dresser ahead, near; a desk lamp on the left, far";
    let goals = [
        "Examine the vase by lamplight.",
        "Inspect keys near a lit lamp.",
        "take the bowl to the lamp",
    ];
    m.set_keep_to_goal(false);
    let free: Vec<Vec<String>> = goals
        .iter()
        .map(|g| {
            m.static_plan(&Query::new(&[], description, g), 1)
                .unwrap()
                .0
        })
        .collect();
    m.set_keep_to_goal(true);
    assert!(m.keeps_to_goal());
    let mut left = 0;
    for (goal, free) in goals.iter().zip(&free) {
        let read = m.read_goal(goal).unwrap().unwrap();
        let filter = StepFilter::new(&read, crate::goal_steps::MIN_CONFIDENCE);
        left += free.iter().filter(|s| !filter.allows(s)).count();
        for width in [1, 3] {
            let plan = m
                .static_plan(&Query::new(&[], description, goal), width)
                .unwrap()
                .0;
            assert!(!plan.is_empty(), "{goal}");
            for step in &plan {
                assert!(filter.allows(step), "{goal}: {step} in {plan:?}");
            }
        }
        let step = m
            .next_step(&Query::new(&[], description, goal).after(&free[..1]))
            .unwrap();
        assert!(filter.allows(&step), "{goal}: {step}");
    }
    assert!(left > 0, "free decoding kept to every parse: {free:?}");
    m.set_keep_to_goal(false);
    for (goal, plan) in goals.iter().zip(&free) {
        assert_eq!(
            &m.static_plan(&Query::new(&[], description, goal), 1)
                .unwrap()
                .0,
            plan
        );
    }
}

#[test]
fn every_step_the_grammar_allows_is_spoken_distinctly() {
    let (m, constants) = bundled();
    let words = step_words(&constants);
    assert_eq!(
        words.speak("PutObject butterknife sinkbasin"),
        "PutObject butter knife sink basin"
    );
    // The grammar was built (no two steps tokenise alike) over every step.
    assert_eq!(m.grammar.steps().len(), grammar_steps(&constants).len());
}

/// Pseudo-random features of `rows` tokens (no particular frame).
fn noise(rows: usize, dim: usize, mut seed: u64) -> Vec<f32> {
    (0..rows * dim)
        .map(|_| {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1);
            ((seed >> 40) as f32 / (1u64 << 24) as f32) - 0.5
        })
        .collect()
}

/// A draft only changes how many passes the "I saw" takes: on the rows and on candle's graph,
/// a draft counted on the model's own answers gives the same text in at most
/// half the passes, and a draft of other texts gives the same text too.
#[test]
fn a_drafted_description_is_the_greedy_one_in_fewer_passes() {
    use crate::saw_draft::SawDraft;
    let dir = envs::bundled::MODEL.require().unwrap();
    let constants =
        Constants::load(&envs::alfred::default_data_dir().join("constants.json")).unwrap();
    for decoding in [Decoding::Rows(None), Decoding::Graph(None)] {
        let mut m = SceneLlm::load_decoding(&dir, &constants, decoding).unwrap();
        m.set_draft(None);
        let dim = m.card().feature_dim;
        let frames: Vec<Vec<f32>> = (0..3).map(|i| noise(30, dim, 5 + i)).collect();
        let plain: Vec<(String, usize)> = frames
            .iter()
            .map(|f| m.describe_counted(f).unwrap())
            .collect();
        let ids: Vec<Vec<u32>> = plain
            .iter()
            .map(|(t, _)| vocab::encode(m.model.tokenizer(), t).unwrap())
            .collect();
        for ((text, passes), ids) in plain.iter().zip(&ids) {
            assert!(ids.len() > 8, "{decoding:?}: {text:?}");
            // Without a draft a pass is a token (the last pass finds the end).
            assert!(
                *passes >= ids.len(),
                "{decoding:?}: {passes} passes, {}",
                ids.len()
            );
        }
        let own = SawDraft::count(ids.iter().chain(&ids).map(Vec::as_slice));
        let other: Vec<Vec<u32>> = ["a sofa on the left, far; a box on the sofa, ahead, near"; 2]
            .iter()
            .map(|t| vocab::encode(m.model.tokenizer(), t).unwrap())
            .collect();
        let other = SawDraft::count(other.iter().map(Vec::as_slice));
        for (f, (text, passes)) in frames.iter().zip(&plain) {
            m.set_draft(Some(own.clone()));
            let (drafted, fewer) = m.describe_counted(f).unwrap();
            assert_eq!(&drafted, text, "{decoding:?}");
            assert!(
                fewer * 2 <= *passes,
                "{decoding:?}: {fewer} passes against {passes}"
            );
            m.set_draft(Some(other.clone()));
            assert_eq!(&m.describe_counted(f).unwrap().0, text, "{decoding:?}");
        }
    }
}
