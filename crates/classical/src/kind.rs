//! Which classical planner: the name a plan carries and the planner a task gets.

use deft_core::problem::Task;

/// Which classical planner produced a plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ClassicalPlanner {
    RrtConnect,
    Cartesian,
}

impl ClassicalPlanner {
    /// The planner for a task: RRT-Connect for free motion, the Cartesian line for constrained motion.
    pub fn for_task(task: Task) -> Self {
        match task {
            Task::Unconstrained => ClassicalPlanner::RrtConnect,
            Task::Constrained => ClassicalPlanner::Cartesian,
        }
    }

    /// `rrt_connect`, `cartesian` (the serde names).
    pub fn as_str(self) -> &'static str {
        match self {
            ClassicalPlanner::RrtConnect => "rrt_connect",
            ClassicalPlanner::Cartesian => "cartesian",
        }
    }
}

impl std::fmt::Display for ClassicalPlanner {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}
