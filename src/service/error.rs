//! The service's one error type and its **one** mapping to `tonic::Status` (DESIGN.md §7).
//!
//! Every handler returns [`ServiceError`]; the lower layers' errors (engine, planner, conversions)
//! convert into it, and [`ServiceError::to_status`] is the only place that picks a gRPC code:
//!
//! | error | code | details |
//! |---|---|---|
//! | [`ServiceError::Invalid`] (malformed request) | `INVALID_ARGUMENT` | `google.rpc.BadRequest`, one field violation per bad field |
//! | [`ServiceError::QueueFull`] | `RESOURCE_EXHAUSTED` | `google.rpc.RetryInfo` |
//! | [`ServiceError::DeadlineExceeded`] | `DEADLINE_EXCEEDED` | |
//! | [`ServiceError::Unavailable`] (starting, draining, engine stopped, a planner not available) | `UNAVAILABLE` | |
//! | [`ServiceError::Internal`] (backend failure) | `INTERNAL` | |

use crate::diffusion::EngineError;
use std::time::Duration;
use tonic::Code;
use tonic_types::{ErrorDetails, FieldViolation, StatusExt};

/// One bad field of a request: its path in the request message and why it is bad.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Violation {
    /// Path of the field in the request, e.g. `problem.start[2]`.
    pub field: String,
    /// Why the value is refused, with the numbers.
    pub reason: String,
}

impl Violation {
    pub fn new(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Violation {
            field: field.into(),
            reason: reason.into(),
        }
    }
}

/// Transport-neutral service errors.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ServiceError {
    /// The request is malformed; at least one violation.
    #[error("invalid request: {}", summary(.0))]
    Invalid(Vec<Violation>),
    /// The engine's queue is full: retry later.
    #[error("the planner is at capacity ({capacity} requests queued); retry later")]
    QueueFull { capacity: usize },
    /// The request's deadline passed; its work was dropped.
    #[error("deadline exceeded while {stage}")]
    DeadlineExceeded { stage: &'static str },
    /// The server cannot take requests now (starting up, draining, engine stopped).
    #[error("unavailable: {0}")]
    Unavailable(String),
    /// A failure inside the server (backend error); never the client's fault.
    #[error("internal error: {0}")]
    Internal(String),
}

fn summary(v: &[Violation]) -> String {
    let mut parts: Vec<String> = v
        .iter()
        .take(3)
        .map(|x| format!("{}: {}", x.field, x.reason))
        .collect();
    if v.len() > 3 {
        parts.push(format!("and {} more", v.len() - 3));
    }
    parts.join("; ")
}

impl ServiceError {
    /// A single-field invalid-argument error.
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        ServiceError::Invalid(vec![Violation::new(field, reason)])
    }

    /// The gRPC code this error maps to.
    pub fn code(&self) -> Code {
        match self {
            ServiceError::Invalid(_) => Code::InvalidArgument,
            ServiceError::QueueFull { .. } => Code::ResourceExhausted,
            ServiceError::DeadlineExceeded { .. } => Code::DeadlineExceeded,
            ServiceError::Unavailable(_) => Code::Unavailable,
            ServiceError::Internal(_) => Code::Internal,
        }
    }

    /// The one mapping to a gRPC status (with rich error details where they help the client).
    pub fn to_status(&self) -> tonic::Status {
        let message = self.to_string();
        match self {
            ServiceError::Invalid(violations) => {
                let fv: Vec<FieldViolation> = violations
                    .iter()
                    .map(|v| FieldViolation::new(v.field.clone(), v.reason.clone()))
                    .collect();
                tonic::Status::with_error_details(
                    Code::InvalidArgument,
                    message,
                    ErrorDetails::with_bad_request(fv),
                )
            }
            ServiceError::QueueFull { .. } => tonic::Status::with_error_details(
                Code::ResourceExhausted,
                message,
                ErrorDetails::with_retry_info(Some(Duration::from_millis(100))),
            ),
            other => tonic::Status::new(other.code(), message),
        }
    }
}

impl From<ServiceError> for tonic::Status {
    fn from(e: ServiceError) -> Self {
        e.to_status()
    }
}

impl From<EngineError> for ServiceError {
    fn from(e: EngineError) -> Self {
        match e {
            EngineError::QueueFull { capacity } => ServiceError::QueueFull { capacity },
            EngineError::DeadlineExceeded { stage } => ServiceError::DeadlineExceeded { stage },
            EngineError::Stopped => ServiceError::Unavailable("the engine has stopped".into()),
            EngineError::Backend(b) => ServiceError::Internal(format!("denoiser: {b}")),
            EngineError::BadSampleCount { got, max } => ServiceError::invalid(
                "options.samples",
                format!("must be in 1..={max}, got {got}"),
            ),
            EngineError::BadSteps { got, max } => ServiceError::invalid(
                "options.steps",
                format!("must be in 1..={max} (the model's training steps), got {got}"),
            ),
        }
    }
}

/// A short name of a gRPC code for metric labels and logs (`OK`, `INVALID_ARGUMENT`, ...).
pub fn code_label(code: Code) -> &'static str {
    match code {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_carries_every_field_violation() {
        let e = ServiceError::Invalid(vec![
            Violation::new("problem.start[2]", "is NaN"),
            Violation::new("options.samples", "must be in 1..=256, got 0"),
        ]);
        let s = e.to_status();
        assert_eq!(s.code(), Code::InvalidArgument);
        let br = s.get_details_bad_request().unwrap();
        let fields: Vec<_> = br
            .field_violations
            .iter()
            .map(|v| v.field.as_str())
            .collect();
        assert_eq!(fields, ["problem.start[2]", "options.samples"]);
        assert!(s.message().contains("problem.start[2]"));
    }

    #[test]
    fn engine_errors_map_to_their_codes() {
        let c = |e: EngineError| ServiceError::from(e).to_status().code();
        assert_eq!(
            c(EngineError::QueueFull { capacity: 4 }),
            Code::ResourceExhausted
        );
        assert_eq!(
            c(EngineError::DeadlineExceeded { stage: "queued" }),
            Code::DeadlineExceeded
        );
        assert_eq!(c(EngineError::Stopped), Code::Unavailable);
        assert_eq!(
            c(EngineError::BadSampleCount { got: 0, max: 256 }),
            Code::InvalidArgument
        );
        let s = ServiceError::from(EngineError::QueueFull { capacity: 4 }).to_status();
        assert!(s.get_details_retry_info().is_some());
    }
}
