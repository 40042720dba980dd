//! The frame every `deft.v1.Planner` handler runs in ([`call`]): request id and span, the deadline
//! from `grpc-timeout`, the in-flight count, panic and cancellation safety, the one error mapping and
//! the `x-request-id` response header.

use super::state::State;
use crate::error::{ServiceError, code_label};
use crate::guard::Reached;
use crate::metrics::{self, InFlight};
use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::{Duration, Instant};
use tokio::task::JoinHandle;
use tonic::metadata::MetadataMap;
use tonic::{Response, Status};
use tracing::Instrument;

/// Parse a `grpc-timeout` header value: up to 8 digits and a unit (H, M, S, m, u, n).
pub fn parse_grpc_timeout(v: &str) -> Option<Duration> {
    if v.len() < 2 || v.len() > 9 {
        return None;
    }
    let (digits, unit) = v.split_at(v.len() - 1);
    if !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// The deadline of a request from its `grpc-timeout`, a little early: tonic's own timer on the same
/// header would otherwise answer CANCELLED a moment before the engine answers DEADLINE_EXCEEDED.
fn deadline(received: Instant, metadata: &MetadataMap) -> Option<Instant> {
    let timeout = metadata
        .get("grpc-timeout")
        .and_then(|v| v.to_str().ok())
        .and_then(parse_grpc_timeout)?;
    let margin = (timeout / 20).min(Duration::from_millis(20));
    Some(received + timeout.saturating_sub(margin))
}

/// Aborts the spawned task when dropped (the client left or the deadline passed): the engine sees its
/// reply channel closed and drops the work.
struct AbortOnDrop<T>(JoinHandle<T>);

impl<T> Drop for AbortOnDrop<T> {
    fn drop(&mut self) {
        self.0.abort();
    }
}

impl<T> Future for AbortOnDrop<T> {
    type Output = Result<T, tokio::task::JoinError>;
    fn poll(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        Pin::new(&mut self.0).poll(cx)
    }
}

/// Per-call facts handed to a handler body.
#[derive(Clone)]
pub(crate) struct Call {
    pub(crate) id: String,
    pub(crate) deadline: Option<Instant>,
    /// The request's span (the body runs in it; the engine records the request's events in it).
    pub(crate) span: tracing::Span,
}

/// The frame every handler runs in: request id and span, deadline, in-flight count, panic and
/// cancellation safety, the one error mapping, the `x-request-id` response header. (The answer
/// is counted in the metrics by [`Guarded`], which also sees the answers given before a handler.)
pub(crate) async fn call<T, F, Fut>(
    state: &Arc<State>,
    method: &'static str,
    metadata: &MetadataMap,
    extensions: &tonic::Extensions,
    body: F,
) -> Result<Response<T>, Status>
where
    T: Send + 'static,
    F: FnOnce(Arc<State>, Call) -> Fut,
    Fut: Future<Output = Result<T, ServiceError>> + Send + 'static,
{
    let received = Instant::now();
    if let Some(r) = extensions.get::<Reached>() {
        r.mark();
    }
    let _in_flight = InFlight::new(&state.in_flight);
    let id = state.request_id(metadata);
    let span = metrics::request_span(method, &id);
    let call = Call {
        id: id.clone(),
        deadline: deadline(received, metadata),
        span: span.clone(),
    };
    let dl = call.deadline;
    let task = AbortOnDrop(tokio::spawn(
        body(state.clone(), call).instrument(span.clone()),
    ));
    let joined = match dl {
        Some(d) => match tokio::time::timeout_at(d.into(), task).await {
            Ok(j) => j,
            Err(_) => Ok(Err(ServiceError::DeadlineExceeded { stage: "planning" })),
        },
        None => task.await,
    };
    let result = match joined {
        Ok(r) => r,
        Err(e) => Err(ServiceError::Internal(if e.is_panic() {
            "the handler panicked (a bug: please report it with the request id)".into()
        } else {
            "the handler was cancelled".into()
        })),
    };
    let elapsed = received.elapsed();
    let code = result
        .as_ref()
        .map_or_else(|e| e.code(), |_| tonic::Code::Ok);
    // Counted by the frame around the service (`guard`), with the code the client receives.
    let _enter = span.enter();
    let header = tonic::metadata::MetadataValue::try_from(id.as_str()).ok();
    match result {
        Ok(body) => {
            tracing::info!(
                code = code_label(code),
                elapsed_ms = elapsed.as_secs_f64() * 1e3,
                "answered"
            );
            let mut resp = Response::new(body);
            if let Some(h) = header {
                resp.metadata_mut().insert("x-request-id", h);
            }
            Ok(resp)
        }
        Err(e) => {
            match code {
                tonic::Code::Internal => {
                    tracing::error!(code = code_label(code), error = %e, "failed")
                }
                _ => {
                    tracing::info!(code = code_label(code), error = %e, elapsed_ms = elapsed.as_secs_f64() * 1e3, "refused")
                }
            }
            let mut status = e.to_status();
            if let Some(h) = header {
                status.metadata_mut().insert("x-request-id", h);
            }
            Err(status)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeout_header_parses() {
        assert_eq!(parse_grpc_timeout("100m"), Some(Duration::from_millis(100)));
        assert_eq!(parse_grpc_timeout("2S"), Some(Duration::from_secs(2)));
        assert_eq!(parse_grpc_timeout("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(parse_grpc_timeout("5u"), Some(Duration::from_micros(5)));
        assert_eq!(parse_grpc_timeout("123456789S"), None);
        assert_eq!(parse_grpc_timeout("m"), None);
        assert_eq!(parse_grpc_timeout("1x"), None);
        assert_eq!(parse_grpc_timeout("-1S"), None);
    }
}
