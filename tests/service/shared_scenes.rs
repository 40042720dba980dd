//! The shared scene store (`deft serve --scene-store redis`) against the real `redis-server`
//! (Debian's package; `make ci-tools` installs it): two `deft serve` processes share it — a PutScene
//! through one is planned in through the other, 1,000 alternating PutScene / Plan calls over both
//! give no `not stored` answer and versions that never go backwards —, eight concurrent writers on
//! one id give the versions 1..=200 once each, the store killed mid-run and brought back (scene_id
//! requests UNAVAILABLE with RetryInfo meanwhile, inline scenes served, healed without a restart, no
//! acknowledged write lost), and the cost of a scene_id resolution against an inline scene.
//!
//! Without `redis-server` on the PATH these tests say so loudly and pass (set
//! `DEFT_REQUIRE_REDIS=1`, as CI does, to make that a failure).

use crate::common::*;
use deft::service::pb;
use deft::service::pb::planner_client::PlannerClient;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};
use tonic::Code;
use tonic::transport::Channel;
use tonic_types::StatusExt;

/// A `redis-server` on a free loopback port, its data (append-only file, fsync per write) in a
/// temporary directory, so that a restart finds what was acknowledged.
struct Redis {
    child: Option<Child>,
    port: u16,
    dir: tempfile::TempDir,
}

impl Redis {
    /// The server, or `None` (after a loud message) when `redis-server` is not installed.
    fn start() -> Option<Redis> {
        if Command::new("redis-server")
            .arg("--version")
            .output()
            .is_err()
        {
            let msg = "redis-server is not installed: the shared scene store tests are SKIPPED \
                       (apt-get install redis-server, or make ci-tools)";
            assert!(std::env::var_os("DEFT_REQUIRE_REDIS").is_none(), "{msg}");
            eprintln!("\n*** {msg} ***\n");
            return None;
        }
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let mut r = Redis {
            child: None,
            port,
            dir: tempfile::tempdir().unwrap(),
        };
        r.up();
        Some(r)
    }

    fn url(&self) -> String {
        format!("redis://127.0.0.1:{}", self.port)
    }

    fn up(&mut self) {
        let child = Command::new("redis-server")
            .args(["--port", &self.port.to_string(), "--bind", "127.0.0.1"])
            .args([
                "--save",
                "",
                "--appendonly",
                "yes",
                "--appendfsync",
                "always",
            ])
            .arg("--dir")
            .arg(self.dir.path())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        self.child = Some(child);
        let t0 = Instant::now();
        while !self.pong() {
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "redis-server never answered"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn pong(&self) -> bool {
        let Ok(mut s) = TcpStream::connect(("127.0.0.1", self.port)) else {
            return false;
        };
        let mut buf = [0u8; 7];
        s.write_all(b"PING\r\n").is_ok() && s.read_exact(&mut buf).is_ok() && &buf == b"+PONG\r\n"
    }

    /// SIGKILL: no shutdown, no last save (what the append-only file holds is what survives).
    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            c.kill().unwrap();
            c.wait().unwrap();
        }
    }
}

impl Drop for Redis {
    fn drop(&mut self) {
        self.kill();
    }
}

/// A `deft serve` process on the shared store.
struct Replica {
    child: Child,
    metrics: SocketAddr,
    client: PlannerClient<Channel>,
}

impl Drop for Replica {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

async fn replica(store: &Redis) -> Replica {
    let mut child = deft_server()
        .args(["serve", "--listen", "127.0.0.1:0"])
        .args(["--metrics-listen", "127.0.0.1:0"])
        .args(["--model", card_path().to_str().unwrap()])
        .args(["--max-batch", "8", "--intra-threads", "1"])
        .args(["--scene-store", "redis", "--scene-store-url", &store.url()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut first)
        .unwrap();
    let field = |name: &str| {
        first
            .split_whitespace()
            .find_map(|w| w.strip_prefix(name))
            .unwrap_or_else(|| panic!("no {name} in {first:?}"))
            .to_string()
    };
    let grpc = field("grpc=");
    let metrics = field("metrics=").parse().unwrap();
    let ch = tonic::transport::Endpoint::from_shared(format!("http://{grpc}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut client = PlannerClient::new(ch);
    // SERVING: a Plan answers.
    let t0 = Instant::now();
    while client
        .plan(plan_request(pb::Task::Unconstrained, 1, 0))
        .await
        .is_err()
    {
        assert!(t0.elapsed() < Duration::from_secs(60), "never SERVING");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    Replica {
        child,
        metrics,
        client,
    }
}

/// `n` small boxes far from the arm's path (version-specific content: `n` and `size`).
fn boxes(n: usize, size: f64) -> pb::Scene {
    pb::Scene {
        objects: (0..n)
            .map(|i| pb::CollisionObject {
                id: format!("b{i}"),
                pose: Some(pb::Pose {
                    position: vec![-0.8, -0.8 + 0.12 * i as f64, 0.1],
                    orientation: vec![0.0, 0.0, 0.0, 1.0],
                }),
                shape: Some(pb::collision_object::Shape::Box(pb::Box {
                    size: vec![size; 3],
                })),
            })
            .collect(),
        padding: 0.0,
    }
}

fn put(id: &str, s: pb::Scene) -> pb::PutSceneRequest {
    pb::PutSceneRequest {
        id: id.into(),
        scene: Some(s),
    }
}

fn found(r: &pb::PlanResponse) -> bool {
    r.status == pb::PlanStatus::Found as i32
}

/// A classical Plan (the direct segment: milliseconds) in the stored scene `id`.
fn plan_in(id: &str) -> pb::PlanRequest {
    let mut r = plan_request(pb::Task::Unconstrained, 1, 7);
    if let Some(p) = r.problem.as_mut() {
        p.scene_id = id.into();
    }
    if let Some(o) = r.options.as_mut() {
        o.planner = pb::PlannerChoice::PlannerRrtConnect as i32;
    }
    r
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_replicas_share_scenes_and_1000_alternating_calls_never_go_back() {
    let Some(store) = Redis::start() else { return };
    let (mut a, mut b) = (replica(&store).await, replica(&store).await);
    // The report: PutScene on one, Plan on the other.
    let v = a
        .client
        .put_scene(put("cell-1", boxes(2, 0.1)))
        .await
        .unwrap();
    assert_eq!(v.get_ref().version, 1);
    let r = b.client.plan(plan_in("cell-1")).await.unwrap().into_inner();
    assert!(found(&r), "{r:?}");
    assert_eq!((r.scene_id.as_str(), r.scene_version), ("cell-1", 1));
    let g = b
        .client
        .get_scene(pb::GetSceneRequest {
            id: "cell-1".into(),
        })
        .await
        .unwrap();
    assert_eq!(
        (g.get_ref().version, g.get_ref().scene.clone()),
        (1, Some(boxes(2, 0.1)))
    );
    // 1,000 calls, round robin over the replicas, PutScene and Plan alternating (each replica does
    // both): every Plan names the version of the put just before it, through the other replica or
    // its own, and versions never go back.
    let (mut not_stored, mut last, mut plans) = (0, 1, 0);
    let t0 = Instant::now();
    for k in 0..1000usize {
        let c = if (k + k / 2) % 2 == 0 {
            &mut a.client
        } else {
            &mut b.client
        };
        if k % 2 == 0 {
            let n = 1 + (k / 2) % 5;
            let v = c
                .put_scene(put("cell-1", boxes(n, 0.1)))
                .await
                .unwrap()
                .into_inner();
            assert_eq!(
                v.version,
                last + 1,
                "call {k}: a put skipped or repeated a version"
            );
            assert_eq!(v.objects as usize, n);
            last = v.version;
        } else {
            match c.plan(plan_in("cell-1")).await {
                Ok(r) => {
                    let r = r.into_inner();
                    assert!(found(&r), "call {k}");
                    assert_eq!(r.scene_version, last, "call {k}: not the version just put");
                    plans += 1;
                }
                Err(s) if s.message().contains("no scene") => not_stored += 1,
                Err(s) => panic!("call {k}: {s:?}"),
            }
        }
    }
    eprintln!(
        "1000 alternating PutScene / Plan calls over two replicas: {plans} plans, {not_stored} not stored, \
         versions 2..={last} in order, {:.2} s",
        t0.elapsed().as_secs_f64()
    );
    assert_eq!((not_stored, plans, last), (0, 500, 501));
    let l = a
        .client
        .list_scenes(pb::ListScenesRequest {})
        .await
        .unwrap()
        .into_inner();
    assert_eq!(l.scenes.len(), 1);
    assert_eq!((l.scenes[0].version, l.scenes[0].objects), (501, 5));
    // A delete through one is seen by the other.
    let d = b
        .client
        .delete_scene(pb::DeleteSceneRequest {
            id: "cell-1".into(),
        })
        .await
        .unwrap();
    assert_eq!(d.get_ref().version, 501);
    let e = a.client.plan(plan_in("cell-1")).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert_eq!(violated_fields(&e), ["problem.scene_id"]);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eight_concurrent_writers_on_one_id_make_each_version_once() {
    let Some(store) = Redis::start() else { return };
    let (a, b) = (replica(&store).await, replica(&store).await);
    let mut tasks = Vec::new();
    for w in 0..8usize {
        let mut c = if w % 2 == 0 {
            a.client.clone()
        } else {
            b.client.clone()
        };
        tasks.push(tokio::spawn(async move {
            let mut made = Vec::new();
            for k in 0..25usize {
                // Content that says who wrote it: writer w's k-th put has w + 1 boxes of size k.
                let s = boxes(w + 1, 0.01 * (k + 1) as f64);
                let v = c
                    .put_scene(put("cell", s.clone()))
                    .await
                    .unwrap()
                    .into_inner();
                made.push((v.version, s));
            }
            made
        }));
    }
    let mut all = Vec::new();
    for t in tasks {
        all.extend(t.await.unwrap());
    }
    all.sort_by_key(|(v, _)| *v);
    let versions: Vec<u64> = all.iter().map(|(v, _)| *v).collect();
    assert_eq!(
        versions,
        (1..=200).collect::<Vec<u64>>(),
        "a version made twice or lost"
    );
    // The stored scene is the one that got the last version, on both replicas.
    for mut c in [a.client.clone(), b.client.clone()] {
        let g = c
            .get_scene(pb::GetSceneRequest { id: "cell".into() })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(g.version, 200);
        assert_eq!(g.scene.as_ref(), Some(&all[199].1));
    }
}

fn store_up(text: &str) -> Option<f64> {
    prom_value(&parse_prometheus(text), "deft_scene_store_up", &[])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_store_down_for_10_s_fails_scene_id_calls_clearly_and_heals_without_a_restart() {
    let Some(mut store) = Redis::start() else {
        return;
    };
    let mut a = replica(&store).await;
    let mut writer = a.client.clone();
    a.client
        .put_scene(put("cell", boxes(1, 0.1)))
        .await
        .unwrap();
    // Writers running while the store is killed: what they were told was stored must survive.
    let acked = tokio::spawn(async move {
        let (mut acked, t0) = (0u64, Instant::now());
        while t0.elapsed() < Duration::from_millis(600) {
            if let Ok(r) = writer.put_scene(put("cell", boxes(2, 0.1))).await {
                acked = acked.max(r.into_inner().version);
            }
        }
        acked
    });
    tokio::time::sleep(Duration::from_millis(300)).await;
    store.kill();
    let acked = acked.await.unwrap();
    assert!(acked >= 2, "no write was acknowledged before the kill");
    let down = Instant::now();
    let inline = || {
        let mut r = plan_in("");
        if let Some(p) = r.problem.as_mut() {
            p.scene = Some(boxes(2, 0.1));
        }
        r
    };
    let (mut inline_ok, mut refused) = (0, 0);
    while down.elapsed() < Duration::from_secs(10) {
        let r = a.client.plan(inline()).await.unwrap().into_inner();
        assert!(found(&r));
        inline_ok += 1;
        let t = Instant::now();
        let s = a.client.plan(plan_in("cell")).await.unwrap_err();
        assert!(
            t.elapsed() < Duration::from_millis(1500),
            "{:?} to refuse",
            t.elapsed()
        );
        assert_eq!(s.code(), Code::Unavailable, "{s:?}");
        assert!(s.message().contains("scene store"), "{}", s.message());
        let retry = s.get_details_retry_info().and_then(|r| r.retry_delay);
        assert!(
            retry.is_some_and(|d| d > Duration::ZERO),
            "no RetryInfo: {s:?}"
        );
        refused += 1;
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    let put_down = a
        .client
        .put_scene(put("cell", boxes(3, 0.1)))
        .await
        .unwrap_err();
    assert_eq!(put_down.code(), Code::Unavailable);
    assert_eq!(store_up(&http_get(a.metrics, "/metrics").await), Some(0.0));
    // Back, on the same data: scene_id Plans succeed again within 2 s, with the last acknowledged
    // version (or a later one: a put whose answer was lost in the kill may have been applied).
    store.up();
    let back = Instant::now();
    let r = loop {
        match a.client.plan(plan_in("cell")).await {
            Ok(r) => break r.into_inner(),
            Err(s) => assert_eq!(s.code(), Code::Unavailable, "{s:?}"),
        }
        assert!(
            back.elapsed() < Duration::from_secs(2),
            "not healed 2 s after the store's return"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let healed = back.elapsed();
    assert!(
        found(&r) && r.scene_version >= acked,
        "{} < {acked}",
        r.scene_version
    );
    eprintln!(
        "store down {:.1} s: {inline_ok} inline Plans served, {refused} scene_id Plans UNAVAILABLE; \
         healed {:.0} ms after its return; acknowledged version {acked}, found {}",
        (back - down).as_secs_f64(),
        healed.as_secs_f64() * 1e3,
        r.scene_version
    );
    // The probe marks the store up again (a probe period later at most).
    let t0 = Instant::now();
    while store_up(&http_get(a.metrics, "/metrics").await) != Some(1.0) {
        assert!(
            t0.elapsed() < Duration::from_secs(2),
            "deft_scene_store_up stays 0"
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
}

/// p50 / p99 of `f`'s time, in ms.
async fn percentiles<F: std::future::Future<Output = ()>>(
    n: usize,
    mut f: impl FnMut() -> F,
) -> (f64, f64) {
    let mut t = Vec::with_capacity(n);
    for _ in 0..n {
        let t0 = Instant::now();
        f().await;
        t.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    (t[n / 2], t[n * 99 / 100])
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_scene_id_resolution_costs_about_a_round_trip_more_than_an_inline_scene() {
    use deft::service::convert_scene::{Fetched, resolve};
    use deft::service::scenes::Scenes;
    use deft::service::scenes::config::{SceneStoreFlags, StoreKind};
    let Some(store) = Redis::start() else { return };
    let flags = SceneStoreFlags {
        kind: Some(StoreKind::Redis),
        url: Some(store.url()),
        prefix: "bench".into(),
        ..SceneStoreFlags::default()
    };
    let (scenes, _) = Scenes::open(&flags.choice(None).unwrap()).await.unwrap();
    let cell = boxes(16, 0.05);
    let checked = deft::service::convert_scene::scene("scene", &cell).unwrap();
    scenes.put("cell", checked).await.unwrap();
    let n = 2000;
    let inline = percentiles(n, || async {
        let w = resolve(&Fetched::default(), Some(&cell), "", &[]).unwrap();
        assert_eq!(w.obstacles.scene().unwrap().len(), 16);
    })
    .await;
    let stored = percentiles(n, || async {
        let f = Fetched(scenes.get("cell").await.unwrap());
        let w = resolve(&f, None, "cell", &[]).unwrap();
        assert_eq!(w.obstacles.scene().unwrap().len(), 16);
        assert_eq!(w.stored.as_ref().map(|s| s.1), Some(1));
    })
    .await;
    eprintln!(
        "resolution of a 16-box scene, {n} times: inline p50 {:.3} ms p99 {:.3} ms; scene_id (Redis, \
         cached) p50 {:.3} ms p99 {:.3} ms; p50 overhead {:.3} ms",
        inline.0,
        inline.1,
        stored.0,
        stored.1,
        stored.0 - inline.0
    );
    // Generous for a shared CI machine (the figure on an idle one is in the printout).
    assert!(stored.0 - inline.0 < 2.0, "{stored:?} vs {inline:?}");
}
