//! The classes a high-level step may name, as the step grammar, the model's words and the
//! supports see them: ALFRED's constants plus the slices, the faucet and the basins.

use envs::alfred::Constants;

use crate::decode::valid_steps;
use crate::prompt::StepWords;
use crate::supports::Places;

/// Every step the grammar allows: ALFRED's classes (and slices) as objects, receptacles by the
/// names plans use (`Sink`, `Bathtub` for the basins).
pub fn grammar_steps(constants: &Constants) -> Vec<String> {
    let (objects, receptacles) = step_classes(constants);
    valid_steps(&objects, &receptacles)
}

/// The class words the model speaks steps with, for every class a step may name.
pub fn step_words(constants: &Constants) -> StepWords {
    let (objects, receptacles) = step_classes(constants);
    StepWords::new(objects.iter().chain(&receptacles).map(String::as_str))
}

/// The object classes and the receptacle classes a step may name.
pub fn step_classes(constants: &Constants) -> (Vec<String>, Vec<String>) {
    let mut objects: Vec<String> = constants.objects.clone();
    objects.extend(
        [
            "AppleSliced",
            "BreadSliced",
            "LettuceSliced",
            "PotatoSliced",
            "TomatoSliced",
            "Faucet",
        ]
        .map(String::from),
    );
    let mut receptacles: Vec<String> = constants.receptacles.clone();
    receptacles.extend(["Sink", "Bathtub"].map(String::from));
    (objects, receptacles)
}

/// The classes a seen object may rest on ([`crate::supports`]).
pub fn places(constants: &Constants) -> Places {
    Places::new(
        &constants.receptacles,
        &constants.movable_receptacles,
        &constants.openable_class_list,
    )
}
