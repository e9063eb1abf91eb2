//! The loop's queries: the next step (grounded in where the frames showed things), another
//! place to look when a step's object never came into view, and a choice among given steps.

use std::collections::BTreeSet;

use envs::alfred::{PlanStep, StepAction};

use super::{Query, SceneLlm};
use crate::error::{PlannerError, Result};
use crate::goal_steps::StepFilter;
use crate::supports::Supports;

/// Where to go for a pickup of `object`: `target` when the frames have shown such an object
/// resting there (or none resting anywhere), else the place most of them were seen on
/// (lower-case, as plans name it), other than the goal's destination (`goal_place`: another
/// instance already there is not the one to move). The language can only guess where things
/// are; the frames show it. A Navigation to the object itself (one on the floor) is kept.
pub fn place_for_pickup(
    target: &str,
    object: &str,
    goal_place: Option<&str>,
    supports: &Supports,
) -> Option<String> {
    if target.eq_ignore_ascii_case(object) {
        return None;
    }
    let on = supports.of_class(object);
    if on.iter().any(|(s, _)| s.eq_ignore_ascii_case(target)) {
        return None;
    }
    on.iter()
        .find(|(s, _)| !goal_place.is_some_and(|g| s.eq_ignore_ascii_case(g)))
        .map(|(s, _)| s.to_lowercase())
}

/// [`place_for_pickup`] on every `Navigation` of a plan that a pickup follows.
pub fn ground_pickups(plan: &mut [String], goal_place: Option<&str>, supports: &Supports) {
    for i in 1..plan.len() {
        let (Some(nav), Some(pick)) = (PlanStep::parse(&plan[i - 1]), PlanStep::parse(&plan[i]))
        else {
            continue;
        };
        if nav.is(StepAction::Navigation) && pick.is(StepAction::PickupObject) {
            if let Some(place) = place_for_pickup(&nav.object, &pick.object, goal_place, supports) {
                plan[i - 1] = format!("Navigation {place}");
            }
        }
    }
}

/// The place a `Navigation` step walks to; a sink is its basin, a bathtub its basin (one
/// place, tried once).
fn place(step: &str) -> Option<&str> {
    step.strip_prefix("Navigation ").map(|p| match p {
        "sink" => "sinkbasin",
        "bathtub" => "bathtubbasin",
        other => other,
    })
}

impl SceneLlm {
    /// One "Next-step:" answer under the step grammar, kept to the goal's reading where the
    /// model keeps to it. With `query.supports`, a Navigation the model would follow with a
    /// pickup goes where the frames showed such an object resting ([`place_for_pickup`]).
    pub fn next_step(&self, query: &Query<'_>) -> Result<String> {
        let mask = self.goal_mask(query.goal, query.seen)?;
        let Some(supports) = query.supports else {
            return self.answer(query, mask.as_deref());
        };
        let goal_place = self.parse_goal(query.goal)?.map(|p| p.destination);
        // Only a Navigation that some pickup the goal allows would send elsewhere is worth
        // decoding the next step for.
        let peek = |step: &str| {
            PlanStep::parse(step).is_some_and(|nav| {
                nav.is(StepAction::Navigation)
                    && self.grammar.kept(mask.as_deref()).any(|s| {
                        s.strip_prefix("PickupObject ").is_some_and(|object| {
                            place_for_pickup(&nav.object, object, goal_place.as_deref(), supports)
                                .is_some()
                        })
                    })
            })
        };
        let (step, next) = self.answer_and_next(query, mask.as_deref(), &peek)?;
        let Some(next) = next else {
            return Ok(step);
        };
        // The same rule a static plan applies, on the answer and the step after it.
        let mut two = [step, next];
        ground_pickups(&mut two, goal_place.as_deref(), supports);
        let [step, _] = two;
        Ok(step)
    }

    /// Where else to go: the model's likeliest `Navigation` after `query.done` to a receptacle
    /// or lamp the frames have shown (`query.seen`), other than those in `tried`, within the
    /// goal's reading (which walks to a lamp only to turn it on). The loop asks it when a
    /// step's object never came into view where the plan led: the decoder's next choices of
    /// place for the object are where an expert would look next. With `inside_first`, the
    /// shown places that open come first. `None` when no such place is left.
    pub fn next_navigation(
        &self,
        query: &Query<'_>,
        tried: &[String],
        inside_first: bool,
    ) -> Result<Option<String>> {
        let seen = query.seen;
        let filter = match &self.goal_encoder {
            Some(e) if self.keeps_to_goal() => self
                .goal_entry(e, query.goal)?
                .read
                .map(|r| StepFilter::in_scene(&r, crate::goal_steps::MIN_CONFIDENCE, seen)),
            _ => None,
        };
        let tried: Vec<&str> = tried.iter().filter_map(|t| place(t)).collect();
        // Only where the frames have shown such a place: a kitchen has no ottoman to walk to.
        let shown: BTreeSet<String> = seen
            .iter()
            .filter_map(|c| place(&format!("Navigation {}", c.to_lowercase())).map(String::from))
            .collect();
        let allowed = |step: &str| {
            place(step).is_some_and(|p| {
                self.places.contains(p) && shown.contains(p) && !tried.contains(&p)
            }) && filter.as_ref().is_none_or(|f| f.allows(step))
        };
        if !self.grammar.steps().iter().any(|s| allowed(s)) {
            return Ok(None);
        }
        // A thing never seen anywhere is likelier inside something closed than on a surface
        // the frames have swept.
        let inside = |step: &str| {
            allowed(step)
                && place(step).is_some_and(|p| {
                    self.support_classes
                        .closed
                        .iter()
                        .any(|c| c.eq_ignore_ascii_case(p))
                })
        };
        let mask = if inside_first && self.grammar.steps().iter().any(|s| inside(s)) {
            self.grammar.mask(inside)
        } else {
            self.grammar.mask(allowed)
        };
        Ok(Some(self.answer(query, Some(&mask))?))
    }

    /// The model's choice among `options` (steps as plans write them); the last option where
    /// the grammar holds none of them.
    pub fn choose_among(&self, query: &Query<'_>, options: &[String]) -> Result<String> {
        let allowed = |step: &str| options.iter().any(|o| o.eq_ignore_ascii_case(step));
        if !self.grammar.steps().iter().any(|s| allowed(s)) {
            return options
                .last()
                .cloned()
                .ok_or_else(|| PlannerError::Invalid("choose_among: no options".into()));
        }
        let mask = self.grammar.mask(allowed);
        self.answer(query, Some(&mask))
    }
}
