//! The oracle: the ground-truth plan, step by step. With it the loop measures the controller
//! alone.

use anyhow::Result;
use envs::alfred::{Plan, PlanStep};
use envs::Observation;

use super::LoopPlanner;
use crate::controller::FrameSink;

/// The ground-truth plan as a loop planner: the step after as many as are done, then Stop.
pub struct OracleLoop {
    steps: Vec<PlanStep>,
}

impl OracleLoop {
    pub fn new(truth: &Plan) -> OracleLoop {
        OracleLoop {
            steps: truth.steps().cloned().collect(),
        }
    }
}

impl FrameSink for OracleLoop {
    fn frame(&mut self, _: &Observation) -> Result<()> {
        Ok(())
    }
}

impl LoopPlanner for OracleLoop {
    fn next_step(&mut self, _saw: &str, done: &[PlanStep]) -> Result<Option<PlanStep>> {
        Ok(self.steps.get(done.len()).cloned())
    }
}
