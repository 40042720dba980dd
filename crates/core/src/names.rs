//! Names given on a command line or in a file (a task, a planner, a scene family, …) that are not one
//! of the names there are: one error type for every name parser of the workspace.

/// Why a name, or a comma-separated list of names, was refused.
///
/// ```
/// use deft_core::names::NameError;
/// let e = NameError::unknown("task", "level", "unconstrained or constrained");
/// assert_eq!(e.to_string(), "unknown task `level`: expected unconstrained or constrained");
/// assert_eq!(NameError::NoneGiven { what: "planner" }.to_string(), "no planner given");
/// ```
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum NameError {
    #[error("unknown {what} `{name}`: expected {expected}")]
    Unknown {
        /// What was being named (`task`, `planner`, `strategy`, `scene family`, …).
        what: &'static str,
        name: String,
        /// The names there are, as a phrase (`one of a, b, c`).
        expected: String,
    },
    #[error("no {what} given")]
    NoneGiven { what: &'static str },
}

impl NameError {
    /// An unknown name.
    pub fn unknown(what: &'static str, name: &str, expected: impl Into<String>) -> Self {
        NameError::Unknown {
            what,
            name: name.to_string(),
            expected: expected.into(),
        }
    }
}
