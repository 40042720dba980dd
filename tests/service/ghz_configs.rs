//! The ghz configurations under `deploy/ghz/` are usable: each names a real method, its `data` is the
//! protobuf JSON of that method's request (parsed with the service's own descriptors, as ghz does with
//! reflection), and the request is accepted by a real server (Plan answers, Validate gets past parsing).

use crate::common::*;
use deft::service::pb;
use prost::Message;
use prost_reflect::{DescriptorPool, DynamicMessage};

#[tokio::test]
async fn every_ghz_config_is_a_valid_request() {
    let pool = DescriptorPool::decode(pb::FILE_DESCRIPTOR_SET).unwrap();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("deploy/ghz");
    let robot = robot();
    let (loader, _) = ort_loader(robot.clone(), 16, 32);
    let server = start(config(), robot, loader).await;
    wait_serving(&server).await;
    let mut c = planner(&server).await;
    let mut seen = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_none_or(|e| e != "json") {
            continue;
        }
        let cfg: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        let call = cfg["call"].as_str().unwrap();
        let (service, method) = call.rsplit_once('.').unwrap();
        let svc = pool
            .get_service_by_name(service)
            .unwrap_or_else(|| panic!("{path:?}: no service {service}"));
        let m = svc
            .methods()
            .find(|m| m.name() == method)
            .unwrap_or_else(|| panic!("{path:?}: no method {method}"));
        let data = serde_json::to_string(&cfg["data"]).unwrap();
        let mut de = serde_json::Deserializer::from_str(&data);
        let msg = DynamicMessage::deserialize(m.input(), &mut de)
            .unwrap_or_else(|e| panic!("{path:?}: data is not a {}: {e}", m.input().full_name()));
        let bytes = msg.encode_to_vec();
        match method {
            "Plan" => {
                let req = pb::PlanRequest::decode(bytes.as_slice()).unwrap();
                let r = c
                    .plan(req)
                    .await
                    .unwrap_or_else(|e| panic!("{path:?}: {e:?}"));
                assert!(r.into_inner().trajectory.is_some(), "{path:?}");
            }
            "Validate" => {
                let req = pb::ValidateRequest::decode(bytes.as_slice()).unwrap();
                assert_eq!(req.trajectory.as_ref().unwrap().points.len(), 50);
                let r = c
                    .validate(req)
                    .await
                    .unwrap_or_else(|e| panic!("{path:?}: {e:?}"));
                assert!(
                    r.into_inner().report.unwrap().passed,
                    "{path:?}: the shipped trajectory is valid"
                );
            }
            other => panic!("{path:?}: unexpected method {other}"),
        }
        seen += 1;
    }
    assert!(seen >= 4, "only {seen} configs");
}
