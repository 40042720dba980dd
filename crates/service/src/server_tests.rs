//! Unit tests of `server.rs` (beside it: the file is at its size limit).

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

/// The loader signals the stop, then its thread is preempted before its task completes (what a
/// loaded machine does): the supervisor must still report the load failure, never a clean stop.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_load_failure_is_reported_even_when_the_loader_is_slow_to_finish() {
    for _ in 0..5 {
        let (tx, rx) = watch::channel(false);
        // The gRPC server notices the drain on the other worker (woken by its timer, not by
        // the loader's thread) and ends at once.
        let grpc_rx = rx.clone();
        let grpc = tokio::spawn(async move {
            while !*grpc_rx.borrow() {
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
            Ok(())
        });
        let loading = tokio::spawn(async move {
            let _ = tx.send(true);
            // Preempted between the signal and the end of the task.
            std::thread::sleep(Duration::from_millis(200));
            Err(ServeError::Load(LoadError::from("corrupt model")))
        });
        let r = supervise(grpc, None, loading, rx, Duration::from_secs(5)).await;
        let e = r.expect_err("a failed load was reported as a clean stop");
        assert!(e.to_string().contains("corrupt model"), "{e}");
    }
}
