//! What the agent's own frames show each object resting on: below an object's lowest pixels in
//! a column, past any movable receptacle it sits in (an apple in a bowl), the first place at a
//! nearby depth is its support. Votes gather over every frame, so a view from the side that
//! sees the cabinet front under a counter's edge is outweighed by the views that see the top.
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

impl Supports {
    /// Add one frame's votes.
    pub fn frame(&mut self, obs: &Observation, places: &Places) {
        let f = &obs.frame;
        let (w, h) = (f.width, f.height);
        let class_of = |i: u32| obs.instances.get(i as usize);
        for y in 0..h.saturating_sub(1) {
            for x in 0..w {
                let at = y * w + x;
                let me = f.instance[at];
                if f.instance[at + w] == me {
                    continue;
                }
                let Some(inst) = class_of(me) else { continue };
                let Some(id) = &inst.object else { continue };
                if places.places.contains(place_class(&inst.class)) {
                    continue;
                }
                // Down the column through what it sits in; the first other thing is its support.
                let mut last_depth = f.depth_m[at];
                let mut support = None;
                for row in y + 1..(y + 1 + SCAN_ROWS).min(h) {
                    let p = row * w + x;
                    let i = f.instance[p];
                    let Some(below) = class_of(i) else { break };
                    if (f.depth_m[p] - last_depth).abs() > MAX_DEPTH_STEP_M {
                        break;
                    }
                    last_depth = f.depth_m[p];
                    if i == me || places.movable.contains(&below.class) {
                        continue;
                    }
                    let class = place_class(&below.class);
                    if below.object.is_some()
                        && places.places.contains(class)
                        && !places.closed.contains(class)
                    {
                        support = Some(class);
                    }
                    break;
                }
                if let Some(s) = support {
                    let entry = self
                        .votes
                        .entry(id.clone())
                        .or_insert_with(|| (inst.class.clone(), BTreeMap::new()));
                    *entry.1.entry(s.to_string()).or_default() += 1;
                }
            }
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
