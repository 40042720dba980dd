//! The HTTP-level frame around `deft.v1.Planner` ([`Guarded`]): what happens to a call before and
//! after tonic decodes it.
//!
//! - **Bearer tokens.** With `--auth-token-file`, a call without a valid `authorization: Bearer …`
//!   header is answered UNAUTHENTICATED before its body is read. (Health and reflection are not
//!   wrapped: they stay open.)
//! - **Undecodable bodies.** tonic answers a body it cannot decode (not protobuf, truncated, a bad
//!   frame header, nesting past the decoder's limit, no message at all) with INTERNAL before any
//!   handler runs. That is the client's fault: such an answer becomes INVALID_ARGUMENT (through
//!   [`ServiceError::to_status`]) naming the field the decoder stopped in, or `body`. A declared size
//!   over `--max-message-bytes` stays OUT_OF_RANGE.
//! - **One count per answer.** Every answer of the service, whoever gave it (a handler, the decoder,
//!   this frame, tonic's own deadline), is counted once in `deft_requests_total` with the code the
//!   client receives, and timed in `deft_request_duration_seconds`. A call whose client went away
//!   before the answer is counted CANCELLED.

use super::auth::Tokens;
use super::error::{ServiceError, Violation, code_label};
use super::metrics;
use std::convert::Infallible;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Poll};
use std::time::Instant;
use tonic::Code;
use tonic::body::Body;
use tonic::codegen::{BoxFuture, Bytes, Service, http};
use tonic::server::NamedService;

/// Marks, in a request's extensions, that a handler received the decoded request: an INTERNAL
/// answer then comes from the handler, not from the decoder.
#[derive(Clone, Default)]
pub struct Reached(Arc<AtomicBool>);

impl Reached {
    /// Called by the handler frame on entry.
    pub fn mark(&self) {
        self.0.store(true, Ordering::SeqCst);
    }

    fn reached(&self) -> bool {
        self.0.load(Ordering::SeqCst)
    }
}

/// The `deft.v1.Planner` method of a request path, as a metric label (a fixed set: an unknown
/// method must not make a new label per path).
pub fn method_label(path: &str) -> &'static str {
    match path.rsplit_once('/').map(|(_, m)| m) {
        Some("Plan") => "Plan",
        Some("Validate") => "Validate",
        Some("GetModelInfo") => "GetModelInfo",
        Some("PlanSequence") => "PlanSequence",
        Some("PutScene") => "PutScene",
        Some("GetScene") => "GetScene",
        Some("ListScenes") => "ListScenes",
        Some("DeleteScene") => "DeleteScene",
        _ => "other",
    }
}

/// The request field a prost decode error stopped in: its message says
/// `failed to decode Protobuf message: Inner.field: Outer.field: reason` (innermost first), which
/// becomes `field.field` from the request down; `body` when it names none.
pub fn decode_error_field(message: &str) -> String {
    let rest = message
        .strip_prefix("failed to decode Protobuf message: ")
        .unwrap_or("");
    let is_ident =
        |s: &str| !s.is_empty() && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
    let mut path: Vec<&str> = rest
        .split(": ")
        .map_while(|part| {
            let (msg, field) = part.split_once('.')?;
            (is_ident(msg) && is_ident(field)).then_some(field)
        })
        .collect();
    path.reverse();
    if path.is_empty() {
        "body".to_string()
    } else {
        path.join(".")
    }
}

/// The answer a decoder failure gets instead of INTERNAL.
fn undecodable(status: &tonic::Status) -> ServiceError {
    let field = decode_error_field(status.message());
    ServiceError::Invalid(vec![Violation::new(
        field,
        format!("the request body cannot be decoded: {}", status.message()),
    )])
}

/// Records one call's answer exactly once: at the first of an answer's code being known, or when
/// dropped unanswered (CANCELLED).
struct Answer {
    method: &'static str,
    received: Instant,
    done: bool,
}

impl Answer {
    fn new(method: &'static str) -> Self {
        Answer {
            method,
            received: Instant::now(),
            done: false,
        }
    }

    fn record(&mut self, code: Code) {
        if !self.done {
            self.done = true;
            metrics::record_request(self.method, code_label(code), self.received.elapsed());
        }
    }
}

impl Drop for Answer {
    fn drop(&mut self) {
        self.record(Code::Cancelled);
    }
}

/// The code of a `grpc-status` header (absent: none yet).
fn grpc_code(headers: &http::HeaderMap) -> Option<Code> {
    headers
        .get("grpc-status")
        .map(|v| Code::from_bytes(v.as_bytes()))
}

/// A response body that records its answer's code from the trailers.
struct CountedBody {
    inner: Body,
    answer: Answer,
}

impl tonic::codegen::Body for CountedBody {
    type Data = Bytes;
    type Error = tonic::Status;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<http_body::Frame<Bytes>, tonic::Status>>> {
        let polled = Pin::new(&mut self.inner).poll_frame(cx);
        match &polled {
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(code) = frame.trailers_ref().and_then(grpc_code) {
                    self.answer.record(code);
                }
            }
            Poll::Ready(Some(Err(s))) => self.answer.record(s.code()),
            // Ended without a status: the client cannot tell what happened.
            Poll::Ready(None) => self.answer.record(Code::Unknown),
            Poll::Pending => {}
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}

/// `deft.v1.Planner` in its frame (see the module docs).
#[derive(Clone)]
pub struct Guarded<S> {
    inner: S,
    tokens: Option<Arc<Tokens>>,
}

impl<S> Guarded<S> {
    /// Wrap `inner`; with `tokens`, only calls bearing one of them get in.
    pub fn new(inner: S, tokens: Option<Arc<Tokens>>) -> Self {
        Guarded { inner, tokens }
    }
}

impl<S: NamedService> NamedService for Guarded<S> {
    const NAME: &'static str = S::NAME;
}

impl<S> Service<http::Request<Body>> for Guarded<S>
where
    S: Service<http::Request<Body>, Response = http::Response<Body>, Error = Infallible>
        + Clone
        + Send
        + 'static,
    S::Future: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = Infallible;
    type Future = BoxFuture<Self::Response, Infallible>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut req: http::Request<Body>) -> Self::Future {
        let method = method_label(req.uri().path());
        let mut answer = Answer::new(method);
        if let Some(tokens) = &self.tokens {
            let header = req.headers().get(http::header::AUTHORIZATION);
            if let Err(why) = tokens.check_header(header.map(|v| v.as_bytes())) {
                tracing::info!(method, reason = %why, "refused: unauthenticated");
                answer.record(Code::Unauthenticated);
                let status = ServiceError::Unauthenticated(why.to_string()).to_status();
                return Box::pin(std::future::ready(Ok(status.into_http())));
            }
        }
        let reached = Reached::default();
        req.extensions_mut().insert(reached.clone());
        // The clone that was polled ready answers this call (tower's readiness contract).
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        Box::pin(async move {
            let resp = match inner.call(req).await {
                Ok(r) => r,
                Err(never) => match never {},
            };
            Ok(finish(resp, &reached, answer))
        })
    }
}

/// Count the answer (now, or from the trailers) and turn a decoder's INTERNAL into
/// INVALID_ARGUMENT.
fn finish(
    resp: http::Response<Body>,
    reached: &Reached,
    mut answer: Answer,
) -> http::Response<Body> {
    match grpc_code(resp.headers()) {
        Some(Code::Internal) if !reached.reached() => {
            let status = tonic::Status::from_header_map(resp.headers())
                .unwrap_or_else(|| tonic::Status::internal("undecodable request"));
            let e = undecodable(&status);
            tracing::info!(method = answer.method, code = code_label(e.code()), error = %e, "refused");
            answer.record(e.code());
            e.to_status().into_http()
        }
        Some(code) => {
            if !reached.reached() {
                tracing::info!(
                    method = answer.method,
                    code = code_label(code),
                    "refused before the handler"
                );
            }
            answer.record(code);
            resp
        }
        None => resp.map(|inner| Body::new(CountedBody { inner, answer })),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn decode_errors_name_the_field_from_the_request_down() {
        let f = decode_error_field(
            "failed to decode Protobuf message: JointTrajectory.points: ValidateRequest.trajectory: delimited length exceeded",
        );
        assert_eq!(f, "trajectory.points");
        let f = decode_error_field(
            "failed to decode Protobuf message: PlanRequest.options: buffer underflow",
        );
        assert_eq!(f, "options");
        assert_eq!(
            decode_error_field("failed to decode Protobuf message: invalid wire type value: 7"),
            "body"
        );
        assert_eq!(
            decode_error_field("Unexpected EOF decoding stream."),
            "body"
        );
    }

    #[test]
    fn method_labels_are_a_fixed_set() {
        assert_eq!(method_label("/deft.v1.Planner/Plan"), "Plan");
        assert_eq!(
            method_label("/deft.v1.Planner/GetModelInfo"),
            "GetModelInfo"
        );
        assert_eq!(method_label("/deft.v1.Planner/Nope"), "other");
        assert_eq!(method_label("garbage"), "other");
    }

    #[test]
    fn an_undecodable_body_is_invalid_argument_naming_the_field() {
        let s = undecodable(&tonic::Status::internal(
            "failed to decode Protobuf message: PlanRequest.options: buffer underflow",
        ))
        .to_status();
        assert_eq!(s.code(), Code::InvalidArgument);
        use tonic_types::StatusExt;
        let fields: Vec<String> = s
            .get_details_bad_request()
            .map(|b| b.field_violations.into_iter().map(|v| v.field).collect())
            .unwrap_or_default();
        assert_eq!(fields, ["options"]);
    }
}
