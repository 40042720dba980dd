//! The service's one error type and its **one** mapping to `tonic::Status` (DESIGN.md §7).
//!
//! Every handler returns [`ServiceError`]; the lower layers' errors (engine, planner, conversions)
//! convert into it, and [`ServiceError::to_status`] is the only place that picks a gRPC code:
//!
//! | error | code | details |
//! |---|---|---|
//! | [`ServiceError::Invalid`] (malformed request) | `INVALID_ARGUMENT` | `google.rpc.BadRequest`, one field violation per bad field |
//! | [`ServiceError::QueueFull`] | `RESOURCE_EXHAUSTED` | `google.rpc.RetryInfo` |
//! | [`ServiceError::ValidatorBusy`] | `RESOURCE_EXHAUSTED` | `google.rpc.RetryInfo` |
//! | [`ServiceError::PlannerBusy`] | `RESOURCE_EXHAUSTED` | `google.rpc.RetryInfo` |
//! | [`ServiceError::DeadlineExceeded`] | `DEADLINE_EXCEEDED` | |
//! | [`ServiceError::Unavailable`] (starting, draining, engine stopped, a planner not available) | `UNAVAILABLE` | |
//! | [`ServiceError::StoreUnavailable`] (the shared scene store cannot be reached) | `UNAVAILABLE` | `google.rpc.RetryInfo` |
//! | [`ServiceError::Internal`] (backend failure) | `INTERNAL` | |
//! | [`ServiceError::Unauthenticated`] (no valid bearer token) | `UNAUTHENTICATED` | |
//!
//! A body that cannot be decoded never reaches a handler: the frame around the planner service
//! (`guard.rs`) turns tonic's INTERNAL for it into [`ServiceError::Invalid`], through this
//! mapping too.

use deft_diffusion::EngineError;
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

/// Longest echo of a client's value in an error (bytes, before the length note).
pub const MAX_ECHO: usize = 120;
/// Longest field path or reason of one violation in a status (bytes).
const MAX_VIOLATION_TEXT: usize = 300;
/// Most bytes of field violations in a `google.rpc.BadRequest` detail (the violations after that are
/// counted in the message, not listed).
const MAX_DETAILS: usize = 1500;
/// Longest status message (bytes). With the details, the trailer stays well under the 8 KiB that
/// clients accept for metadata, whatever the request held (grpc-message is percent-encoded, the
/// details, which repeat the message, base64: under 3 × 600 + 4/3 × (600 + 1500 + 650) bytes).
const MAX_MESSAGE: usize = 600;

/// `s` as it may appear in an error: at most `max` bytes (cut at a character boundary) and, when cut,
/// how long it was.
pub fn truncate(s: &str, max: usize) -> std::borrow::Cow<'_, str> {
    if s.len() <= max {
        return s.into();
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}… ({} characters)", &s[..end], s.chars().count()).into()
}

/// `s` with every number longer than 20 characters (how `{}` prints 1e308, or 1e-300) written in
/// scientific notation (`1e308`), other text untouched (a 309-digit number in a message, say).
pub fn compact_numbers(s: &str) -> std::borrow::Cow<'_, str> {
    const LONG: usize = 20;
    let b = s.as_bytes();
    let is_num = |c: u8| c.is_ascii_digit() || c == b'.';
    let mut out = String::new();
    let (mut i, mut copied) = (0, 0);
    while i < b.len() {
        if !is_num(b[i]) {
            i += 1;
            continue;
        }
        let start = i;
        while i < b.len() && is_num(b[i]) {
            i += 1;
        }
        // A whole number, not digits inside a word or a hash.
        let alone = (start == 0 || !b[start - 1].is_ascii_alphanumeric())
            && (i == b.len() || !b[i].is_ascii_alphanumeric());
        if i - start > LONG
            && alone
            && let Ok(v) = s[start..i].parse::<f64>()
        {
            out.push_str(&s[copied..start]);
            out.push_str(&format!("{v:e}"));
            copied = i;
        }
    }
    if copied == 0 {
        return s.into();
    }
    out.push_str(&s[copied..]);
    out.into()
}

/// An error and its sources on one line, `: `-separated, a source left out when the text so far
/// already says it (most errors here include their source's message in their own): what `deft`
/// prints when a command fails (no text said twice or three times).
pub fn error_line(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        let text = s.to_string();
        if !out.contains(&text) {
            out.push_str(": ");
            out.push_str(&text);
        }
        source = s.source();
    }
    compact_numbers(&out).into_owned()
}

/// A client's value echoed in an error message: a prefix of [`MAX_ECHO`] bytes and its length.
pub fn echo(s: &str) -> std::borrow::Cow<'_, str> {
    truncate(s, MAX_ECHO)
}

/// How long a client is told to wait before retrying a call the scene store could not answer (the
/// store's probe runs every 250 ms).
pub const STORE_RETRY: Duration = Duration::from_millis(500);

/// Transport-neutral service errors.
#[derive(Debug, Clone, thiserror::Error)]
pub enum ServiceError {
    /// The request is malformed; at least one violation.
    #[error("invalid request: {}", summary(.0))]
    Invalid(Vec<Violation>),
    /// The engine's queue is full: retry later.
    #[error("the planner is at capacity ({capacity} requests queued); retry later")]
    QueueFull { capacity: usize },
    /// Every Validate permit is taken (`--validate-concurrency`): retry later.
    #[error("the validator is at capacity ({limit} at a time, all busy); retry later")]
    ValidatorBusy { limit: usize },
    /// Every Plan / PlanSequence permit is taken (`--max-plans-in-flight`): retry later.
    #[error("the planner is at capacity ({limit} plans in flight, all busy); retry later")]
    PlannerBusy { limit: usize },
    /// The request's deadline passed; its work was dropped.
    #[error("deadline exceeded while {stage}")]
    DeadlineExceeded { stage: &'static str },
    /// The server cannot take requests now (starting up, draining, engine stopped).
    #[error("unavailable: {0}")]
    Unavailable(String),
    /// The shared scene store cannot be reached: a request naming a stored scene, or a scene RPC,
    /// can be retried (inline scenes are not affected).
    #[error("unavailable: {0}")]
    StoreUnavailable(String),
    /// A failure inside the server (backend error); never the client's fault.
    #[error("internal error: {0}")]
    Internal(String),
    /// The request has no valid bearer token (the server was started with `--auth-token-file`).
    #[error("unauthenticated: {0}")]
    Unauthenticated(String),
    /// What the request names does not exist (GetScene / DeleteScene of an id not stored).
    #[error("not found: {0}")]
    NotFound(String),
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
            ServiceError::QueueFull { .. }
            | ServiceError::ValidatorBusy { .. }
            | ServiceError::PlannerBusy { .. } => Code::ResourceExhausted,
            ServiceError::DeadlineExceeded { .. } => Code::DeadlineExceeded,
            ServiceError::Unavailable(_) | ServiceError::StoreUnavailable(_) => Code::Unavailable,
            ServiceError::Internal(_) => Code::Internal,
            ServiceError::Unauthenticated(_) => Code::Unauthenticated,
            ServiceError::NotFound(_) => Code::NotFound,
        }
    }

    /// The one mapping to a gRPC status (with rich error details where they help the client).
    ///
    /// The message and the details are bounded ([`truncate`]) so that the trailer always fits the
    /// clients' metadata limit: a long reason is cut, and violations beyond the details' budget are
    /// counted in the message instead of listed (the first one always is).
    pub fn to_status(&self) -> tonic::Status {
        let mut message = truncate(&compact_numbers(&self.to_string()), MAX_MESSAGE).into_owned();
        match self {
            ServiceError::Invalid(violations) => {
                let mut fv: Vec<FieldViolation> = Vec::new();
                let mut used = 0;
                for v in violations {
                    let field = truncate(&v.field, MAX_VIOLATION_TEXT);
                    let reason = compact_numbers(&v.reason);
                    let reason = truncate(&reason, MAX_VIOLATION_TEXT);
                    used += field.len() + reason.len();
                    if !fv.is_empty() && used > MAX_DETAILS {
                        break;
                    }
                    fv.push(FieldViolation::new(field, reason));
                }
                if fv.len() < violations.len() {
                    message.push_str(&format!(
                        " ({} field violations, the first {} in the details)",
                        violations.len(),
                        fv.len()
                    ));
                }
                tonic::Status::with_error_details(
                    Code::InvalidArgument,
                    message,
                    ErrorDetails::with_bad_request(fv),
                )
            }
            ServiceError::QueueFull { .. }
            | ServiceError::ValidatorBusy { .. }
            | ServiceError::PlannerBusy { .. } => tonic::Status::with_error_details(
                Code::ResourceExhausted,
                message,
                ErrorDetails::with_retry_info(Some(Duration::from_millis(100))),
            ),
            ServiceError::StoreUnavailable(_) => tonic::Status::with_error_details(
                Code::Unavailable,
                message,
                ErrorDetails::with_retry_info(Some(STORE_RETRY)),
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
    fn statuses_stay_small_whatever_the_violations_hold() {
        // A 100,000-character value echoed, and many long violations.
        let long = "é".repeat(100_000);
        let cut = echo(&long);
        assert!(cut.len() < MAX_ECHO + 40, "{}", cut.len());
        assert!(cut.ends_with("(100000 characters)"), "{cut}");
        let e = ServiceError::Invalid(
            (0..64)
                .map(|i| Violation::new(format!("f{i}{long}"), long.clone()))
                .collect(),
        );
        let s = e.to_status();
        assert!(s.message().len() < 700, "{}", s.message().len());
        assert!(s.details().len() < 2800, "{}", s.details().len());
        let br = s.get_details_bad_request().unwrap();
        assert!(!br.field_violations.is_empty());
        assert!(br.field_violations[0].field.starts_with("f0"));
        assert!(
            s.message().contains("64 field violations"),
            "{}",
            s.message()
        );
        // Short violations are untouched.
        let s = ServiceError::invalid("problem.goal", "is in self-collision").to_status();
        assert_eq!(
            s.message(),
            "invalid request: problem.goal: is in self-collision"
        );
    }

    #[test]
    fn huge_and_tiny_numbers_are_printed_compactly() {
        let huge = format!("{}", 1e308);
        assert_eq!(huge.len(), 309);
        let e = ServiceError::invalid(
            "problem.max_duration",
            format!("is {huge}, must be in (0, 3600]; also {} and 0.25", 1e-300),
        );
        let s = e.to_status();
        let reason = &s.get_details_bad_request().unwrap().field_violations[0].description;
        assert_eq!(
            reason,
            "is 1e308, must be in (0, 3600]; also 1e-300 and 0.25"
        );
        assert!(s.message().contains("is 1e308, must"), "{}", s.message());
        assert_eq!(
            compact_numbers("3.141592653589793 rad"),
            "3.141592653589793 rad"
        );
        let hash = "sha256 7d0123456789012345678901234bfe";
        assert_eq!(compact_numbers(hash), hash);
        assert_eq!(
            compact_numbers("-123456789012345678901234.5"),
            "-1.2345678901234569e23"
        );
    }

    #[test]
    fn an_error_line_says_each_text_once() {
        #[derive(Debug, thiserror::Error)]
        #[error("cannot read /x.pem: {0}")]
        struct Read(#[source] std::io::Error);
        #[derive(Debug, thiserror::Error)]
        #[error("TLS: {0}")]
        struct Tls(#[source] Read);
        #[derive(Debug, thiserror::Error)]
        #[error("starting")]
        struct Start(#[source] Read);
        let io = || std::io::Error::new(std::io::ErrorKind::NotFound, "no such file");
        assert_eq!(
            error_line(&Tls(Read(io()))),
            "TLS: cannot read /x.pem: no such file"
        );
        // A source the message does not include is kept.
        assert_eq!(
            error_line(&Start(Read(io()))),
            "starting: cannot read /x.pem: no such file"
        );
        let e = anyhow::Error::new(Tls(Read(io()))).context("serve");
        let e: &(dyn std::error::Error + 'static) = e.as_ref();
        assert_eq!(
            error_line(e),
            "serve: TLS: cannot read /x.pem: no such file"
        );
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
