//! The card loader on the fixture card: loading, URDF disagreements, the ONNX graph check.

mod consistency;

use super::*;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/tiny-denoiser.json")
}

#[test]
fn loads_the_fixture_card() {
    let r = Robot::panda().unwrap();
    let c = ModelCard::load(&fixture(), &r).unwrap();
    assert_eq!(c.horizon, 16);
    assert_eq!(c.channels(), 14);
    assert_eq!(
        c.schedule.alphas_cumprod.len(),
        c.schedule.num_train_timesteps
    );
    assert!(c.onnx_path().exists());
    assert_eq!(c.task_index(Task::Constrained), Some(1));
}

#[test]
fn refuses_a_card_that_disagrees_with_the_urdf() {
    let r = Robot::panda().unwrap();
    let text = std::fs::read_to_string(fixture()).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["normalization"]["q_hi"][3] = serde_json::json!(0.0);
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("card.json");
    std::fs::write(&p, v.to_string()).unwrap();
    let e = ModelCard::load(&p, &r).unwrap_err().to_string();
    assert!(
        e.contains("normalization.q_hi") && e.contains("joint 3"),
        "{e}"
    );

    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["inference"]["timesteps"][0] = serde_json::json!(81);
    std::fs::write(&p, v.to_string()).unwrap();
    let e = ModelCard::load(&p, &r).unwrap_err().to_string();
    assert!(e.contains("inference.timesteps"), "{e}");

    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["joint_names"][0] = serde_json::json!("other_joint");
    std::fs::write(&p, v.to_string()).unwrap();
    assert!(
        ModelCard::load(&p, &r)
            .unwrap_err()
            .to_string()
            .contains("joint_names")
    );
}

#[test]
fn check_io_names_the_mismatch() {
    let r = Robot::panda().unwrap();
    let c = ModelCard::load(&fixture(), &r).unwrap();
    let good_in = vec![
        (
            "sample".to_string(),
            "float32".to_string(),
            vec![-1, 16, 14],
        ),
        ("timestep".into(), "int64".into(), vec![-1]),
        ("embodiment".into(), "float32".into(), vec![-1, 28]),
        ("task".into(), "float32".into(), vec![-1, 2]),
    ];
    let good_out = vec![("x0".to_string(), "float32".to_string(), vec![-1, 16, 14])];
    c.check_io(&good_in, &good_out).unwrap();
    let mut bad = good_in.clone();
    bad[0].2 = vec![-1, 32, 14];
    assert!(
        c.check_io(&bad, &good_out)
            .unwrap_err()
            .to_string()
            .contains("onnx.inputs.sample")
    );
    let mut bad = good_in.clone();
    bad[1].1 = "int32".into();
    assert!(
        c.check_io(&bad, &good_out)
            .unwrap_err()
            .to_string()
            .contains("element type int32")
    );
    let mut bad = good_in;
    bad.remove(3);
    assert!(
        c.check_io(&bad, &good_out)
            .unwrap_err()
            .to_string()
            .contains("no inputs `task`")
    );
}
