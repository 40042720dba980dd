//! `deft serve` with a model that cannot load, end to end (the real binary): it always exits non-zero
//! with the reason as its last line, also while clients poll health during the startup, and a
//! different ONNX file under the card's name is refused naming both hashes.

use crate::common;

use common::deft_server;
use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn sha256(path: &Path) -> String {
    let out = Command::new("sha256sum").arg(path).output().unwrap();
    String::from_utf8(out.stdout)
        .unwrap()
        .split_whitespace()
        .next()
        .unwrap()
        .to_string()
}

/// A model directory: the fixture card over `onnx` bytes, the card's hash set to `hash` (None: the
/// bytes' own hash).
fn model_dir(onnx: &[u8], hash: Option<&str>) -> (tempfile::TempDir, PathBuf) {
    let dir = tempfile::tempdir().unwrap();
    let onnx_path = dir.path().join("tiny-denoiser.onnx");
    std::fs::write(&onnx_path, onnx).unwrap();
    let mut card: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(fixture("tiny-denoiser.json")).unwrap())
            .unwrap();
    let own = sha256(&onnx_path);
    card["onnx"]["sha256"] = serde_json::json!(hash.unwrap_or(&own));
    let card_path = dir.path().join("card.json");
    std::fs::write(&card_path, card.to_string()).unwrap();
    (dir, card_path)
}

/// Run `deft serve` on `card` while `pollers` threads run `deft healthcheck` against it in a loop;
/// the exit code and stderr.
fn serve_while_polling(card: &Path, pollers: usize) -> (Option<i32>, String) {
    let mut child = deft_server()
        .args([
            "serve",
            "--listen",
            "127.0.0.1:0",
            "--metrics-listen",
            "off",
        ])
        .args(["--model", card.to_str().unwrap(), "--intra-threads", "1"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = child.stderr.take().unwrap();
    let logs = std::thread::spawn(move || {
        let mut s = String::new();
        stderr.read_to_string(&mut s).unwrap();
        s
    });
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let done = Arc::new(AtomicBool::new(false));
    let polls: Vec<_> = line
        .split_whitespace()
        .find_map(|w| w.strip_prefix("grpc="))
        .map(|addr| {
            (0..pollers)
                .map(|_| {
                    let (addr, done) = (addr.to_string(), done.clone());
                    std::thread::spawn(move || {
                        while !done.load(Ordering::SeqCst) {
                            let _ = deft_server()
                                .args(["healthcheck", "--addr", &addr, "--timeout", "1s"])
                                .stdout(Stdio::null())
                                .stderr(Stdio::null())
                                .status();
                        }
                    })
                })
                .collect()
        })
        .unwrap_or_default();
    let t0 = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if t0.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            panic!("deft serve did not exit after a failed load");
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    done.store(true, Ordering::SeqCst);
    for p in polls {
        p.join().unwrap();
    }
    (status.code(), logs.join().unwrap())
}

#[test]
fn a_corrupt_model_always_exits_non_zero_with_the_reason_while_health_is_polled() {
    // A model ONNX Runtime cannot parse, under a card whose hash matches it (so that the load gets as
    // far as ONNX Runtime).
    let garbage: Vec<u8> = (0..20_000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    let (_dir, card) = model_dir(&garbage, None);
    for run in 0..30 {
        let (code, logs) = serve_while_polling(&card, 2);
        assert_eq!(code, Some(2), "run {run}: exit {code:?}; stderr:\n{logs}");
        let last = logs.lines().last().unwrap_or_default();
        assert!(
            last.starts_with("error: loading the model"),
            "run {run}: last line {last:?}"
        );
    }
}

#[test]
fn a_different_onnx_file_under_the_cards_name_is_refused_naming_both_hashes() {
    let other =
        std::fs::read(Path::new(env!("CARGO_MANIFEST_DIR")).join("models/deft-panda-nocond.onnx"))
            .unwrap();
    let card_hash = sha256(&fixture("tiny-denoiser.onnx"));
    let (dir, card) = model_dir(&other, Some(&card_hash));
    let file_hash = sha256(&dir.path().join("tiny-denoiser.onnx"));
    assert_ne!(file_hash, card_hash);
    let (code, logs) = serve_while_polling(&card, 0);
    assert_eq!(code, Some(2), "{logs}");
    let last = logs.lines().last().unwrap_or_default();
    assert!(
        last.contains(&card_hash) && last.contains(&file_hash),
        "{last}"
    );
}

/// Start-up errors say each text once on their last line, and a missing ONNX file is said
/// to be missing (not "cannot read model card").
#[test]
fn start_up_errors_say_each_text_once() {
    let dir = tempfile::tempdir().unwrap();
    let card = dir.path().join("card.json");
    std::fs::copy(fixture("tiny-denoiser.json"), &card).unwrap();
    let missing = dir.path().join("missing");
    let fixture_card = fixture("tiny-denoiser.json");
    let m = missing.to_str().unwrap();
    let cases: [(&Path, Vec<&str>, &str, &str); 3] = [
        (&card, vec![], "tiny-denoiser.onnx", "does not exist"),
        (
            &fixture_card,
            vec!["--tls-cert", m, "--tls-key", m],
            "missing",
            "cannot read",
        ),
        (
            &fixture_card,
            vec!["--auth-token-file", m],
            "missing",
            "cannot read",
        ),
    ];
    for (model, extra, name, words) in cases {
        let out = deft_server()
            .args([
                "serve",
                "--listen",
                "127.0.0.1:0",
                "--metrics-listen",
                "off",
            ])
            .args(["--model", model.to_str().unwrap()])
            .args(&extra)
            .stdout(Stdio::null())
            .output()
            .unwrap();
        assert_eq!(out.status.code(), Some(2), "{extra:?}");
        let stderr = String::from_utf8_lossy(&out.stderr);
        let last = stderr.lines().last().unwrap_or_default();
        assert!(last.contains(words), "{extra:?}: {last}");
        assert!(!last.contains("cannot read model card"), "{last}");
        assert_eq!(last.matches(name).count(), 1, "{extra:?}: {last}");
        assert!(last.matches("(os error").count() <= 1, "{last}");
    }
}
