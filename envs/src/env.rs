//! The `Env` trait every backend implements, and what one step returns.

use std::fmt;

use serde::{Deserialize, Serialize};

use crate::action::Action;
use crate::alfred::Episode;
use crate::error::Result;
use crate::geometry::Pose;
use crate::object::{ObjectId, WorldState};

/// Why an action failed: THOR's `lastActionSuccess = false` with its reason. Data, not an error.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ActionFailure {
    /// The cell ahead is not navigable.
    Blocked,
    /// The horizon would leave AI2-THOR's range.
    HorizonLimit {
        horizon_deg: i32,
    },
    /// No object with this id exists in the scene.
    NoSuchObject {
        object: ObjectId,
    },
    /// Out of view, beyond reach, or shut inside a closed container.
    NotVisible {
        object: ObjectId,
    },
    /// The object class does not support the action (not pickupable, not openable, …).
    Unsupported {
        object: ObjectId,
        property: String,
    },
    HandFull {
        holding: ObjectId,
    },
    HandEmpty,
    /// The receptacle does not accept this class (ALFRED's `VAL_RECEPTACLE_OBJECTS`).
    NotAllowedIn {
        object: ObjectId,
        receptacle: ObjectId,
    },
    /// A closed container cannot take or give objects.
    ReceptacleClosed {
        receptacle: ObjectId,
    },
    /// Open an open object, close a closed one, toggle to the current state, slice twice.
    AlreadyInState {
        object: ObjectId,
        state: String,
    },
    /// Slicing needs a knife in hand.
    NoKnife,
    /// Refused by AI2-THOR itself (through the bridge), with its `errorMessage`.
    Thor {
        message: String,
    },
}

impl fmt::Display for ActionFailure {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ActionFailure::Blocked => f.write_str("blocked: the cell ahead is not navigable"),
            ActionFailure::HorizonLimit { horizon_deg } => {
                write!(
                    f,
                    "horizon {horizon_deg}° is outside AI2-THOR's range [-30, 60]"
                )
            }
            ActionFailure::NoSuchObject { object } => write!(f, "no object {object} in the scene"),
            ActionFailure::NotVisible { object } => {
                write!(f, "{object} is not visible within 1.5 m")
            }
            ActionFailure::Unsupported { object, property } => {
                write!(f, "{object} is not {property}")
            }
            ActionFailure::HandFull { holding } => write!(f, "the hand already holds {holding}"),
            ActionFailure::HandEmpty => f.write_str("the hand is empty"),
            ActionFailure::NotAllowedIn { object, receptacle } => {
                write!(f, "{receptacle} does not accept {}", object.object_type())
            }
            ActionFailure::ReceptacleClosed { receptacle } => write!(f, "{receptacle} is closed"),
            ActionFailure::AlreadyInState { object, state } => {
                write!(f, "{object} is already {state}")
            }
            ActionFailure::NoKnife => f.write_str("slicing needs a knife in hand"),
            ActionFailure::Thor { message } => write!(f, "AI2-THOR refused: {message}"),
        }
    }
}

/// The result of one low-level step.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepOutcome {
    /// `None` when the action succeeded.
    pub failure: Option<ActionFailure>,
    /// The agent's pose after the step.
    pub pose: Pose,
}

impl StepOutcome {
    pub fn succeeded(&self) -> bool {
        self.failure.is_none()
    }
}

/// An ALFRED environment: the built-in simulator, or AI2-THOR through the bridge.
pub trait Env {
    /// Restore the episode's scene and put the agent at its start pose.
    fn reset(&mut self, episode: &Episode) -> Result<Pose>;
    /// Execute one action. A refused action is `Ok` with a failure; `Err` is a broken backend.
    fn step(&mut self, action: &Action) -> Result<StepOutcome>;
    /// The state goal conditions read.
    fn world_state(&self) -> Result<WorldState>;
    /// What the agent sees now: the frame, its camera and the instance table.
    fn observe(&self) -> Result<crate::Observation>;
}
