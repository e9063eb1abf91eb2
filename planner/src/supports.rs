//! What the agent's own frames show each object resting on: below an object's lowest pixels in
//! a column, past any movable receptacle it sits in (an apple in a bowl), the first place at a
//! nearby depth is its support. Votes gather over every frame, and a closed drawer or cabinet
//! is never one (see [`Places::closed`]).
//! The plans name this place as the Navigation before a pickup ("Navigation diningtable,
//! PickupObject apple"), which the language alone can only guess.

use std::collections::{BTreeMap, BTreeSet, HashMap};

use envs::{ObjectId, Observation};

/// Rows scanned below an object's lowest pixel, through what it sits in.
const SCAN_ROWS: usize = 40;
/// Depth step (metres) between an object's lowest pixel and its support's first pixel: a
/// resting object touches it, a nearer object hangs in front of whatever shows below it.
const MAX_DEPTH_STEP_M: f32 = 0.3;

/// The places every object seen so far rests on, by votes of its lowest pixels.
#[derive(Clone, Debug, Default)]
pub struct Supports {
    /// Object → (its class, support class → pixels).
    votes: HashMap<ObjectId, (String, BTreeMap<String, u32>)>,
}

/// The classes a support may be: the places plans navigate to (`Constants::receptacles`),
/// with the movable receptacles looked through.
#[derive(Clone, Debug)]
pub struct Places {
    pub places: BTreeSet<String>,
    pub movable: BTreeSet<String>,
    /// Places that open (drawers, cabinets, a microwave): what shows is their closed front or
    /// top, whose box in these scenes meets the counter or desk around it at its height, and
    /// what is seen resting there rests on that furniture, not in them.
    pub closed: BTreeSet<String>,
}

impl Places {
    pub fn new(receptacles: &[String], movable: &[String], openable: &[String]) -> Places {
        let movable: BTreeSet<String> = movable.iter().cloned().collect();
        Places {
            places: receptacles
                .iter()
                .filter(|r| !movable.contains(*r))
                .cloned()
                .collect(),
            movable,
            closed: openable.iter().cloned().collect(),
        }
    }
}

/// The class plans navigate to for `class`: the basin of a sink or a bathtub.
fn place_class(class: &str) -> &str {
    match class {
        "Sink" => "SinkBasin",
        "Bathtub" => "BathtubBasin",
        c => c,
    }
}

/// What an instance of a frame is, for the scan.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Kind {
    /// The floor, a wall, nothing: the scan stops, no support.
    Background,
    /// An object that may rest on something.
    Object,
    /// A movable receptacle: an object may rest on it, and the scan looks through it.
    Movable,
    /// A place an object may rest on.
    Place,
    /// A place that opens: the scan stops, no support.
    Closed,
}

impl Supports {
    /// Add one frame's votes.
    pub fn frame(&mut self, obs: &Observation, places: &Places) {
        let f = &obs.frame;
        let (w, h) = (f.width, f.height);
        let kinds: Vec<Kind> = obs
            .instances
            .iter()
            .map(|inst| {
                let class = place_class(&inst.class);
                if inst.object.is_none() {
                    Kind::Background
                } else if places.movable.contains(&inst.class) {
                    Kind::Movable
                } else if places.closed.contains(class) {
                    Kind::Closed
                } else if places.places.contains(class) {
                    Kind::Place
                } else {
                    Kind::Object
                }
            })
            .collect();
        let kind = |i: u32| kinds.get(i as usize).copied().unwrap_or(Kind::Background);
        // (object instance, support instance) → pixels, for this frame.
        let mut votes: HashMap<(u32, u32), u32> = HashMap::new();
        for y in 0..h.saturating_sub(1) {
            for x in 0..w {
                let at = y * w + x;
                let me = f.instance[at];
                if f.instance[at + w] == me || !matches!(kind(me), Kind::Object | Kind::Movable) {
                    continue;
                }
                // Down the column through what it sits in; the first other thing is its support.
                let mut last_depth = f.depth_m[at];
                for row in y + 1..(y + 1 + SCAN_ROWS).min(h) {
                    let p = row * w + x;
                    let i = f.instance[p];
                    if (f.depth_m[p] - last_depth).abs() > MAX_DEPTH_STEP_M {
                        break;
                    }
                    last_depth = f.depth_m[p];
                    match kind(i) {
                        _ if i == me => continue,
                        Kind::Movable => continue,
                        Kind::Place => *votes.entry((me, i)).or_default() += 1,
                        _ => {}
                    }
                    break;
                }
            }
        }
        for ((i, j), n) in votes {
            let (Some(inst), Some(place)) =
                (obs.instances.get(i as usize), obs.instances.get(j as usize))
            else {
                continue;
            };
            let Some(id) = &inst.object else { continue };
            let entry = self
                .votes
                .entry(id.clone())
                .or_insert_with(|| (inst.class.clone(), BTreeMap::new()));
            *entry
                .1
                .entry(place_class(&place.class).to_string())
                .or_default() += n;
        }
    }

    /// The support of one object: the class with most votes (ties: the first by name).
    pub fn of_object(&self, id: &ObjectId) -> Option<&str> {
        let (_, votes) = self.votes.get(id)?;
        votes
            .iter()
            .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))
            .map(|(c, _)| c.as_str())
    }

    /// Where the objects of `class` (any case) were seen resting: each support class with the
    /// number of such objects on it, most first (ties by name).
    pub fn of_class(&self, class: &str) -> Vec<(String, usize)> {
        let mut count: BTreeMap<&str, usize> = BTreeMap::new();
        for (id, (c, _)) in &self.votes {
            if c.eq_ignore_ascii_case(class) {
                if let Some(s) = self.of_object(id) {
                    *count.entry(s).or_default() += 1;
                }
            }
        }
        let mut out: Vec<(String, usize)> =
            count.into_iter().map(|(s, n)| (s.to_string(), n)).collect();
        out.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        out
    }

    /// Every object with a support, and its class.
    pub fn objects(&self) -> impl Iterator<Item = (&ObjectId, &str)> {
        self.votes.iter().map(|(id, (c, _))| (id, c.as_str()))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use envs::geometry::{Camera, Pose};
    use envs::render::Frame;
    use envs::Instance;
    use nalgebra::Point3;

    fn places() -> Places {
        let s = |v: &[&str]| v.iter().map(|c| c.to_string()).collect::<Vec<_>>();
        Places::new(
            &s(&["CounterTop", "Drawer", "Bowl", "SinkBasin"]),
            &s(&["Bowl"]),
            &s(&["Drawer"]),
        )
    }

    /// A one-column frame: `column` top to bottom as instance indices into `instances` (the
    /// first is the floor), every pixel at `depth` metres.
    pub(crate) fn frame(classes: &[&str], column: &[u32], depth: &[f32]) -> Observation {
        let instances = classes
            .iter()
            .enumerate()
            .map(|(i, c)| Instance {
                object: (i > 0).then(|| ObjectId(format!("{c}|{i}"))),
                class: c.to_string(),
            })
            .collect();
        Observation {
            pose: Pose {
                cell: (0, 0),
                y_m: 0.9,
                heading: 0,
                horizon_deg: 30,
            },
            camera: Camera::new(Point3::new(0.0, 1.5, 0.0), 0.0, 30.0),
            frame: Frame {
                width: 1,
                height: column.len(),
                rgb: vec![0; 3 * column.len()],
                depth_m: depth.to_vec(),
                instance: column.to_vec(),
            },
            instances,
        }
    }

    #[test]
    fn an_object_rests_on_the_place_below_it_through_the_bowl_it_is_in() {
        let classes = ["Floor", "Apple", "Bowl", "CounterTop"];
        let mut s = Supports::default();
        // Apple, apple, bowl, counter, counter: the bowl is looked through.
        s.frame(&frame(&classes, &[1, 1, 2, 3, 3], &[1.0; 5]), &places());
        assert_eq!(s.of_class("apple"), vec![("CounterTop".to_string(), 1)]);
        assert_eq!(s.of_object(&ObjectId("Apple|1".into())), Some("CounterTop"));
    }

    #[test]
    fn a_closed_front_a_far_surface_and_the_floor_are_no_supports() {
        let classes = ["Floor", "Apple", "Drawer", "CounterTop"];
        let mut s = Supports::default();
        s.frame(&frame(&classes, &[1, 2, 3], &[1.0; 3]), &places());
        // The counter 2 m behind the apple's lowest pixel: the apple hangs in front of it.
        s.frame(&frame(&classes, &[1, 3], &[1.0, 3.0]), &places());
        s.frame(&frame(&classes, &[1, 0], &[1.0, 1.0]), &places());
        assert!(s.of_class("Apple").is_empty());
    }

    #[test]
    fn a_sink_is_named_by_its_basin_and_votes_add_up_over_frames() {
        let classes = ["Floor", "Mug", "Sink", "CounterTop"];
        let mut s = Supports::default();
        s.frame(&frame(&classes, &[1, 2], &[1.0; 2]), &places());
        s.frame(&frame(&classes, &[1, 2], &[1.0; 2]), &places());
        s.frame(&frame(&classes, &[1, 3], &[1.0; 2]), &places());
        assert_eq!(s.of_object(&ObjectId("Mug|1".into())), Some("SinkBasin"));
    }
}
