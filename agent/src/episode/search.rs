//! The search for a step's object elsewhere: when a step's object never came into view where
//! the plan led, the loop drops that walk from what the model reads as done and asks for
//! another place, then retries the step there.

use envs::alfred::{PlanStep, StepAction};

/// Other places the planner may name for one step whose object never came into view.
const MAX_OTHER_PLACES: usize = 3;

/// A search for a step's object elsewhere: the step that found nothing, the Navigations tried
/// for it, whether the next step asked for is the next place, and the place reached. Where
/// what never came into view is a thing to handle, not a place (a pan to put the ladle in, a
/// potato to slice), the step at the reached place is that step again, after opening the
/// place if the model opens it: the model, free, takes whatever it sees there instead (a pot
/// for the pan). Where it is a place (a cabinet to open, a lamp), another place may do.
pub(super) struct Search {
    pub(super) step: String,
    pub(super) tried: Vec<String>,
    pub(super) asking: bool,
    pub(super) finds: bool,
    /// No frame has shown what it finds: it is likelier inside something closed.
    pub(super) hidden: bool,
    pub(super) reached: Option<Reached>,
}

/// The place a search walked to, and whether it was opened since.
pub(super) struct Reached {
    pub(super) place: String,
    pub(super) opened: bool,
}

impl Search {
    /// The search's step succeeded at the reached place. Where the plan first walked to the
    /// thing itself ("Navigation pot" for a pot in the fridge), the context reads the walk to
    /// the place as that walk, the way ALFRED's plans write it ("Navigation pot, OpenObject
    /// fridge, PutObject dishsponge pot, PickupObject pot"), so the model goes on as they do
    /// (read as "Navigation fridge", it closes the fridge next, the pot left inside).
    pub(super) fn found(self, context: &mut [PlanStep]) {
        let (Some(r), Some(first)) = (
            self.reached.as_ref(),
            self.tried.first().and_then(|t| PlanStep::parse(t)),
        ) else {
            return;
        };
        if !self.finds
            || !self
                .step
                .split_whitespace()
                .skip(1)
                .any(|w| w == first.object)
        {
            return;
        }
        if let Some(walk) = context
            .iter_mut()
            .rev()
            .find(|s| s.is(StepAction::Navigation) && s.object == r.place)
        {
            *walk = first;
        }
    }

    /// The steps the model may choose between at a reached place: the step the search is for,
    /// and before it the place's opening where it opens.
    pub(super) fn retry_options(&self, openable: &[String]) -> Option<Vec<String>> {
        let r = self.reached.as_ref().filter(|_| self.finds)?;
        let mut options = Vec::new();
        if !r.opened && openable.iter().any(|o| o.eq_ignore_ascii_case(&r.place)) {
            options.push(format!("OpenObject {}", r.place));
        }
        options.push(self.step.clone());
        Some(options)
    }
}

/// After `step` found no object where the last Navigation of `context` led: drop that
/// Navigation and what followed it from `context`, record it as tried, and ask for another
/// place next. False when there is no Navigation to replace, or the places are used up.
pub(super) fn other_place(
    context: &mut Vec<PlanStep>,
    search: &mut Option<Search>,
    step: &PlanStep,
    finds: bool,
    hidden: bool,
) -> bool {
    let name = step.to_string();
    let Some(at) = context.iter().rposition(|s| s.is(StepAction::Navigation)) else {
        return false;
    };
    let s = match search {
        Some(s) if s.step == name => s,
        _ => search.insert(Search {
            step: name,
            tried: Vec::new(),
            asking: false,
            finds,
            hidden,
            reached: None,
        }),
    };
    s.hidden = hidden;
    // The context may read the walk to the place reached as the plan's first walk.
    let walked = s.reached.take().map_or_else(
        || context[at].to_string(),
        |r| format!("Navigation {}", r.place),
    );
    if s.tried.len() >= MAX_OTHER_PLACES {
        return false;
    }
    s.tried.push(walked);
    s.asking = true;
    context.truncate(at);
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steps(plan: &str) -> Vec<PlanStep> {
        plan.split(", ").filter_map(PlanStep::parse).collect()
    }

    fn names(plan: &[PlanStep]) -> String {
        plan.iter()
            .map(ToString::to_string)
            .collect::<Vec<_>>()
            .join(", ")
    }

    #[test]
    fn at_a_reached_place_the_search_offers_its_opening_then_its_step() {
        let openable = ["Fridge", "Cabinet"].map(String::from);
        let mut context = steps("Navigation countertop, PickupObject knife, Navigation potato");
        let mut search = None;
        let slice = steps("SliceObject potato").remove(0);
        assert!(other_place(&mut context, &mut search, &slice, true, false));
        let s = search.as_mut().expect("a search begins");
        // Still walking: no retry yet.
        assert_eq!(s.retry_options(&openable), None);
        s.reached = Some(Reached {
            place: "fridge".into(),
            opened: false,
        });
        assert_eq!(
            s.retry_options(&openable),
            Some(vec![
                "OpenObject fridge".to_string(),
                "SliceObject potato".to_string()
            ])
        );
        s.reached = Some(Reached {
            place: "fridge".into(),
            opened: true,
        });
        assert_eq!(
            s.retry_options(&openable),
            Some(vec!["SliceObject potato".to_string()])
        );
        // A place that does not open offers the step alone.
        s.reached = Some(Reached {
            place: "sinkbasin".into(),
            opened: false,
        });
        assert_eq!(
            s.retry_options(&openable),
            Some(vec!["SliceObject potato".to_string()])
        );
        // The step finds nothing there either: the next place is asked for, not the step.
        context.extend(steps("Navigation sinkbasin"));
        assert!(other_place(&mut context, &mut search, &slice, true, false));
        let s = search.as_ref().expect("the search goes on");
        assert_eq!(s.retry_options(&openable), None);
        assert!(s.asking);

        // A cabinet that never came into view is a place: at a drawer the model is free to
        // use the drawer instead.
        let mut context = steps("Navigation cabinet");
        let mut search = None;
        let open = steps("OpenObject cabinet").remove(0);
        assert!(other_place(&mut context, &mut search, &open, false, false));
        let s = search.as_mut().expect("a search begins");
        s.reached = Some(Reached {
            place: "drawer".into(),
            opened: false,
        });
        assert_eq!(s.retry_options(&openable), None);
    }

    /// The context after a search for `step`, begun after `before`, reached `place`, the steps
    /// `there` were done and `step` succeeded.
    fn found_after(before: &str, step: &str, place: &str, there: &str) -> String {
        let mut context = steps(before);
        let mut search = None;
        let step = steps(step).remove(0);
        assert!(other_place(&mut context, &mut search, &step, true, false));
        let mut s = search.take().expect("a search begins");
        s.reached = Some(Reached {
            place: place.into(),
            opened: true,
        });
        context.extend(steps(there));
        s.found(&mut context);
        names(&context)
    }

    #[test]
    fn a_thing_found_where_the_search_went_reads_as_the_walk_to_it() {
        // The pot was not where "Navigation pot" led; it is in the fridge.
        assert_eq!(
            found_after(
                "Navigation sinkbasin, PickupObject dishsponge, Navigation pot",
                "PutObject dishsponge pot",
                "fridge",
                "Navigation fridge, OpenObject fridge"
            ),
            "Navigation sinkbasin, PickupObject dishsponge, Navigation pot, OpenObject fridge"
        );
        // A tomato first looked for on the counter: the walk to the fridge stays as it is.
        assert_eq!(
            found_after(
                "Navigation countertop",
                "PickupObject tomato",
                "fridge",
                "Navigation fridge, OpenObject fridge"
            ),
            "Navigation fridge, OpenObject fridge"
        );
    }

    #[test]
    fn another_place_drops_the_last_navigation_and_what_followed_it() {
        let mut context = steps(
            "Navigation countertop, PickupObject knife, Navigation fridge, OpenObject fridge",
        );
        let mut search = None;
        let tomato = steps("SliceObject tomato").remove(0);
        assert!(other_place(&mut context, &mut search, &tomato, true, false));
        assert_eq!(names(&context), "Navigation countertop, PickupObject knife");
        let s = search.as_ref().expect("a search begins");
        assert_eq!(s.tried, ["Navigation fridge"]);
        assert!(s.asking);

        // The next place found nothing either: it joins the tried ones, the search goes on.
        context.extend(steps("Navigation diningtable"));
        assert!(other_place(&mut context, &mut search, &tomato, true, false));
        assert_eq!(
            search.as_ref().map(|s| s.tried.clone()),
            Some(vec![
                "Navigation fridge".to_string(),
                "Navigation diningtable".to_string()
            ])
        );
        context.extend(steps("Navigation sinkbasin"));
        assert!(other_place(&mut context, &mut search, &tomato, true, false));
        // Three other places in all, then the step fails as before.
        context.extend(steps("Navigation cabinet"));
        assert!(!other_place(
            &mut context,
            &mut search,
            &tomato,
            true,
            false
        ));
        assert_eq!(
            names(&context),
            "Navigation countertop, PickupObject knife, Navigation cabinet"
        );
    }

    #[test]
    fn another_object_starts_its_own_search_and_a_plan_without_navigation_has_none() {
        let mut context = steps("Navigation fridge");
        let mut search = None;
        let apple = steps("PickupObject apple").remove(0);
        assert!(other_place(&mut context, &mut search, &apple, true, false));
        context.extend(steps("Navigation countertop, PickupObject apple"));
        let cup = steps("PutObject apple cup").remove(0);
        assert!(other_place(&mut context, &mut search, &cup, true, false));
        let s = search.as_ref().expect("the cup's search");
        assert_eq!(s.step, "PutObject apple cup");
        assert_eq!(s.tried, ["Navigation countertop"]);

        let mut bare = steps("OpenObject drawer");
        let mut none = None;
        assert!(!other_place(&mut bare, &mut none, &apple, true, false));
        assert!(none.is_none());
        assert_eq!(bare.len(), 1);
    }
}
