//! Scene-LLM's two queries as text around the 3D tokens (the paper's prompt formats):
//!
//! - frame query: `[3D] <frame tokens> [/3D] I saw` → the egocentric description;
//! - planning query: `[3D] <scene tokens> [/3D]` + the current frame description + the task
//!   (ALFRED's goal instruction) + the completed steps + `Next-step:` → one step.
//!
//! The completed steps are written as the earlier answers, `Next-step: s1. Next-step: s2.`, so
//! the query for step k+1 is the query for step k followed by its answer: one teacher-forced
//! sequence trains every step of a plan, and static planning keeps one KV cache.
//!
//! Steps are spoken with the class names' words (`PickupObject baseball bat`), the words the
//! instructions use, and mapped back to LLM-Planner's names (`baseballbat`) by [`StepWords`].

use std::collections::BTreeMap;

use crate::semantic::class_phrase;

/// Where the projected voxel tokens go: between `before` and `after`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Prompt {
    pub before: String,
    pub after: String,
}

/// What follows each step's answer, before the next one.
pub const STEP_END: &str = ".";
/// What asks for a step.
pub const NEXT_STEP: &str = " Next-step:";

/// The egocentric query; the model continues after "I saw".
pub fn frame_query() -> Prompt {
    Prompt {
        before: String::new(),
        after: " I saw".into(),
    }
}

/// The planning query; the model continues after the last "Next-step:". `completed` are the
/// steps as [`StepWords::speak`] writes them.
pub fn planning_query(frame_description: &str, task: &str, completed: &[String]) -> Prompt {
    let mut after = format!(
        " I saw {}. Task: {}.",
        frame_description.trim().trim_end_matches('.'),
        task.trim().trim_end_matches('.'),
    );
    for step in completed {
        after.push_str(&format!("{NEXT_STEP} {step}{STEP_END}"));
    }
    after.push_str(NEXT_STEP);
    Prompt {
        before: String::new(),
        after,
    }
}

/// A planning prompt with its ` Task: … .` words taken out, for a model that reads the goal as
/// goal tokens instead (`[goal] … [/goal]` before the 3D tokens). `task` is the text given to
/// [`planning_query`]; a prompt without it is returned as it is.
pub fn without_task(prompt: &str, task: &str) -> String {
    prompt.replacen(
        &format!(" Task: {}.", task.trim().trim_end_matches('.')),
        "",
        1,
    )
}

/// A planning prompt with the goal parser's sentence before its first step:
/// ` I saw … . Goal: put a hot apple in the fridge. Next-step: …`.
pub fn with_goal_line(prompt: &str, sentence: &str) -> String {
    let line = format!(" Goal: {}.", sentence.trim().trim_end_matches('.'));
    match prompt.find(NEXT_STEP) {
        Some(at) => format!("{}{line}{}", &prompt[..at], &prompt[at..]),
        None => format!("{prompt}{line}"),
    }
}

/// LLM-Planner's lower-case class names ↔ the classes' words (`sinkbasin` ↔ `sink basin`).
#[derive(Clone, Debug, Default)]
pub struct StepWords {
    phrases: BTreeMap<String, String>,
}

impl StepWords {
    /// From ALFRED's class names (`BaseballBat`, `SinkBasin`, …).
    pub fn new<'a>(classes: impl IntoIterator<Item = &'a str>) -> StepWords {
        StepWords {
            phrases: classes
                .into_iter()
                .map(|c| (c.to_lowercase(), class_phrase(c)))
                .collect(),
        }
    }

    /// `"PickupObject baseballbat"` → `"PickupObject baseball bat"`; unknown names stay.
    pub fn speak(&self, step: &str) -> String {
        let mut words = step.split_whitespace();
        let mut out: Vec<String> = words.next().map(str::to_string).into_iter().collect();
        out.extend(words.map(|name| {
            let lower = name.to_lowercase();
            self.phrases.get(&lower).cloned().unwrap_or(lower)
        }));
        out.join(" ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planning_queries_read_as_the_paper_lays_them_out() {
        let p = planning_query(
            "a mug on the counter, a fridge to the left.",
            "Put a chilled mug in the cabinet.",
            &["Navigation counter top".into(), "PickupObject mug".into()],
        );
        assert_eq!(p.before, "");
        assert_eq!(
            p.after,
            " I saw a mug on the counter, a fridge to the left. Task: Put a chilled mug in the \
             cabinet. Next-step: Navigation counter top. Next-step: PickupObject mug. Next-step:"
        );
        assert_eq!(
            planning_query("x", "y", &[]).after,
            " I saw x. Task: y. Next-step:"
        );
        assert_eq!(frame_query().after, " I saw");
        let goal = "Put a chilled mug in the cabinet.";
        let with = planning_query("a mug", goal, &["Navigation fridge".into()]).after;
        assert_eq!(
            without_task(&with, goal),
            " I saw a mug. Next-step: Navigation fridge. Next-step:"
        );
        assert_eq!(
            with_goal_line(&without_task(&with, goal), "put a cold mug in the cabinet"),
            " I saw a mug. Goal: put a cold mug in the cabinet. Next-step: Navigation fridge. \
             Next-step:"
        );
    }

    #[test]
    fn each_query_extends_the_previous_one_by_its_answer() {
        let steps = ["Navigation fridge".to_string(), "OpenObject fridge".into()];
        for k in 0..steps.len() {
            let this = planning_query("d", "t", &steps[..k]).after;
            let next = planning_query("d", "t", &steps[..=k]).after;
            assert_eq!(
                next,
                format!("{this} {}{STEP_END}{NEXT_STEP}", steps[k]),
                "step {k}"
            );
        }
    }

    #[test]
    fn steps_are_spoken_with_the_class_words() {
        let w = StepWords::new(["BaseballBat", "SinkBasin", "Sink", "CD"]);
        assert_eq!(
            w.speak("PickupObject baseballbat"),
            "PickupObject baseball bat"
        );
        assert_eq!(w.speak("PutObject cd sink"), "PutObject cd sink");
        assert_eq!(w.speak("Navigation sinkbasin"), "Navigation sink basin");
        assert_eq!(w.speak("Stop"), "Stop");
        assert_eq!(w.speak("Navigation zebra"), "Navigation zebra");
    }
}
