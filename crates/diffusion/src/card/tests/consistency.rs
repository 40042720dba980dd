//! The card's own consistency: its ONNX file and hash, `dt`, the embodiment size, the tensor
//! shapes it describes, the robot name.

use crate::card::*;

fn fixture_value() -> serde_json::Value {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny-denoiser.json");
    serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
}

/// Write `v` as a card next to a copy of the fixture's ONNX file (or `onnx` bytes) and load it.
fn load_with(v: &serde_json::Value, onnx: Option<&[u8]>) -> Result<ModelCard, CardError> {
    let dir = tempfile::tempdir().unwrap();
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures");
    let bytes = match onnx {
        Some(b) => b.to_vec(),
        None => std::fs::read(fixture.join("tiny-denoiser.onnx")).unwrap(),
    };
    std::fs::write(dir.path().join("tiny-denoiser.onnx"), bytes).unwrap();
    let p = dir.path().join("card.json");
    std::fs::write(&p, v.to_string()).unwrap();
    ModelCard::load(&p, &Robot::panda().unwrap())
}

#[test]
fn a_missing_onnx_file_is_said_to_be_missing() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("card.json");
    std::fs::write(&p, fixture_value().to_string()).unwrap();
    let e = ModelCard::load(&p, &Robot::panda().unwrap())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("ONNX file")
            && e.contains("tiny-denoiser.onnx")
            && e.contains("does not exist")
            && !e.contains("cannot read model card"),
        "{e}"
    );
}

#[test]
fn the_fixture_card_carries_its_files_hash() {
    let c = load_with(&fixture_value(), None).unwrap();
    assert_eq!(c.onnx_file_sha256.len(), 64);
    assert_eq!(Some(&c.onnx_file_sha256), c.onnx.sha256.as_ref());
}

#[test]
fn a_different_onnx_file_is_refused_naming_both_hashes() {
    let v = fixture_value();
    let card_hash = v["onnx"]["sha256"].as_str().unwrap().to_string();
    let e = load_with(&v, Some(b"not the model")).unwrap_err();
    let msg = e.to_string();
    assert!(msg.contains("onnx.sha256"), "{msg}");
    assert!(msg.contains(&card_hash), "{msg}");
    let CardError::OnnxHash { card, file, .. } = &e else {
        panic!("{e:?}")
    };
    assert_eq!(card, &card_hash);
    assert_ne!(file, &card_hash);
    assert!(msg.contains(file.as_str()), "{msg}");
    // A card without a hash is refused too (the file could be anything).
    let mut v = fixture_value();
    v["onnx"]["sha256"] = serde_json::Value::Null;
    let msg = load_with(&v, None).unwrap_err().to_string();
    assert!(msg.contains("onnx.sha256"), "{msg}");
}

#[test]
fn each_unchecked_field_changed_alone_is_refused_with_both_values() {
    type Case = (
        &'static str,
        fn(&mut serde_json::Value),
        &'static str,
        &'static str,
        &'static str,
    );
    let cases: [Case; 5] = [
        (
            "dt",
            |v| v["dt"] = serde_json::json!(0.25),
            "dt",
            "0.25",
            "0.3333",
        ),
        (
            "embodiment size",
            |v| v["embodiment_layout"]["count"] = serde_json::json!(21),
            "embodiment_layout.count",
            "21",
            "28",
        ),
        (
            "embodiment input shape",
            |v| v["onnx"]["inputs"][2]["shape"][1] = serde_json::json!(21),
            "onnx.inputs.embodiment",
            "21",
            "28",
        ),
        (
            "output shape",
            |v| v["onnx"]["outputs"][0]["shape"][1] = serde_json::json!(32),
            "onnx.outputs.x0",
            "32",
            "16",
        ),
        (
            "robot name",
            |v| v["robot"] = serde_json::json!("fr3"),
            "robot",
            "fr3",
            "panda",
        ),
    ];
    for (what, change, field, card, expected) in cases {
        let mut v = fixture_value();
        change(&mut v);
        let msg = match load_with(&v, None) {
            Ok(_) => panic!("{what}: a card with a changed {field} was accepted"),
            Err(e) => e.to_string(),
        };
        for part in [field, card, expected] {
            assert!(msg.contains(part), "{what}: {part:?} not in {msg:?}");
        }
    }
}
