//! The shared scene store on Redis 7 (`--scene-store redis`): every replica reads and writes the same
//! keys, so a scene put through one replica is planned in through any other.
//!
//! **Keys** (one hash slot, `{PREFIX}`): `{PREFIX}:scene:<id>` a hash — `v` the version, `g` the write's
//! generation (a store-wide counter, unique per write: what the caches compare), `n` the object count,
//! `json` the scene in the proto's JSON shape —, `{PREFIX}:ids` the set of stored ids (the 1024 bound,
//! ListScenes), `{PREFIX}:gen` the generation counter.
//!
//! **Writes** are Lua scripts, which Redis runs atomically: PutScene reads the version, refuses a new
//! id when the store is full, and writes version + 1 in one step — a compare-and-set that no other
//! writer can interleave, so two replicas never make the same version and no write is lost. A write is
//! acknowledged after Redis answered (with `appendfsync always`, as the shipped overlay runs it, after
//! Redis's fsync): a replica that crashes after its answer loses nothing.
//!
//! **Reads** go through a per-replica cache of parsed scenes keyed by id and generation: every read is
//! one round trip that sends the cached generation and gets back the version and generation alone when
//! they are unchanged, the whole scene otherwise. A read therefore never answers a version older than
//! the newest one acknowledged before it began, on any replica, and a scene is parsed once per write.
//!
//! **Faults**: every operation is bounded ([`OP_TIMEOUT`]); a store that refuses, times out or fails is
//! [`ScenesError::Unreachable`]. A probe every [`PROBE_EVERY`] keeps `deft_scene_store_up` and the log
//! (one line when the store goes, one when it is back, with the outage's length) current and replaces
//! the connection after a failed probe, so a store that returns is used again within a probe period,
//! without a restart.

use super::config::RedisTarget;
use super::{SceneInfo, ScenesError};
use crate::metrics;
use deft_core::scene::{MAX_STORED, Scene, SceneJson, StoreError, StoredScene, check_id};
use redis::aio::{ConnectionManager, ConnectionManagerConfig};
use redis::{Client, IntoConnectionInfo, Script};
use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, RwLock, Weak};
use std::time::{Duration, Instant};

/// The longest one store operation may take before it is answered as unreachable.
pub const OP_TIMEOUT: Duration = Duration::from_millis(1000);
/// How often the store's reachability is probed.
pub const PROBE_EVERY: Duration = Duration::from_millis(250);

/// KEYS: scene, ids, gen. ARGV: id, json, objects, max stored. → {version, stored, generation}, or
/// {0, stored} when the store is full.
const PUT: &str = r"
local v = tonumber(redis.call('HGET', KEYS[1], 'v')) or 0
local n = redis.call('SCARD', KEYS[2])
if v == 0 and n >= tonumber(ARGV[4]) then return {0, n} end
local g = redis.call('INCR', KEYS[3])
redis.call('HSET', KEYS[1], 'v', v + 1, 'g', g, 'n', ARGV[3], 'json', ARGV[2])
redis.call('SADD', KEYS[2], ARGV[1])
return {v + 1, redis.call('SCARD', KEYS[2]), g}
";

/// KEYS: scene. ARGV: the cached generation (or ''). → {} (not stored), {v, g} (unchanged) or
/// {v, g, json}.
const GET: &str = r"
local r = redis.call('HMGET', KEYS[1], 'v', 'g')
if not r[1] then return {} end
if r[2] == ARGV[1] then return {r[1], r[2]} end
return {r[1], r[2], redis.call('HGET', KEYS[1], 'json')}
";

/// KEYS: scene, ids. ARGV: id. → {version removed or 0, stored}.
const DELETE: &str = r"
local v = tonumber(redis.call('HGET', KEYS[1], 'v')) or 0
if v > 0 then
  redis.call('DEL', KEYS[1])
  redis.call('SREM', KEYS[2], ARGV[1])
end
return {v, redis.call('SCARD', KEYS[2])}
";

/// KEYS: ids. ARGV: the scene key prefix. → {id, v, n, id, v, n, …}.
const LIST: &str = r"
local out = {}
for _, id in ipairs(redis.call('SMEMBERS', KEYS[1])) do
  local r = redis.call('HMGET', ARGV[1] .. id, 'v', 'n')
  if r[1] then
    table.insert(out, id)
    table.insert(out, r[1])
    table.insert(out, r[2] or '0')
  end
end
return out
";

/// One cached scene: the write's generation and the parsed version.
#[derive(Debug)]
struct Cached {
    generation: String,
    stored: StoredScene,
}

/// Whether the store answered lately, and since when it did not.
#[derive(Debug, Default)]
struct Reachability {
    down: AtomicBool,
    since: Mutex<Option<Instant>>,
}

/// The shared store (see the module documentation).
pub struct SharedScenes {
    client: Client,
    conn: RwLock<ConnectionManager>,
    prefix: String,
    /// What logs and errors show: the URL, no credentials.
    url: String,
    cache: Mutex<HashMap<String, Cached>>,
    reach: Reachability,
    scripts: [Script; 4],
}

impl std::fmt::Debug for SharedScenes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SharedScenes")
            .field("url", &self.url)
            .field("prefix", &self.prefix)
            .finish_non_exhaustive()
    }
}

fn manager(client: &Client) -> Result<ConnectionManager, redis::RedisError> {
    let config = ConnectionManagerConfig::new()
        .set_connection_timeout(Some(Duration::from_millis(500)))
        .set_response_timeout(Some(OP_TIMEOUT))
        .set_number_of_retries(1)
        .set_min_delay(Duration::from_millis(50))
        .set_max_delay(Duration::from_millis(200));
    ConnectionManager::new_lazy_with_config(client.clone(), config)
}

fn corrupt(id: &str, reason: impl std::fmt::Display) -> ScenesError {
    ScenesError::Corrupt {
        id: id.to_string(),
        reason: reason.to_string(),
    }
}

impl SharedScenes {
    /// A store on `target`, its probe started (on the current tokio runtime). The store need not be
    /// up: until it is, its operations are unreachable and the server serves everything else.
    pub fn connect(target: &RedisTarget) -> Result<Arc<Self>, ScenesError> {
        let bad = |e: redis::RedisError| ScenesError::Unreachable {
            store: target.url.clone(),
            op: "connect",
            reason: e.to_string(),
        };
        let info = target.url.as_str().into_connection_info().map_err(bad)?;
        let mut settings = info.redis_settings().clone();
        if let Some(user) = &target.user {
            settings = settings.set_username(user);
        }
        if let Some(pw) = &target.password {
            settings = settings.set_password(pw);
        }
        let info = info.set_redis_settings(settings);
        let client = match &target.ca_pem {
            Some(ca) => Client::build_with_tls(
                info,
                redis::TlsCertificates {
                    client_tls: None,
                    root_cert: Some(ca.clone()),
                },
            ),
            None => Client::open(info),
        }
        .map_err(bad)?;
        let store = Arc::new(SharedScenes {
            conn: RwLock::new(manager(&client).map_err(bad)?),
            client,
            prefix: format!("{{{}}}", target.prefix),
            url: target.url.clone(),
            cache: Mutex::new(HashMap::new()),
            reach: Reachability::default(),
            scripts: [PUT, GET, DELETE, LIST].map(Script::new),
        });
        metrics::record_store_up(true);
        spawn_probe(Arc::downgrade(&store));
        Ok(store)
    }

    /// The store's URL (no credentials).
    pub fn url(&self) -> &str {
        &self.url
    }

    fn scene_key(&self, id: &str) -> String {
        format!("{}:scene:{id}", self.prefix)
    }

    fn ids_key(&self) -> String {
        format!("{}:ids", self.prefix)
    }

    fn cache(&self) -> std::sync::MutexGuard<'_, HashMap<String, Cached>> {
        self.cache.lock().unwrap_or_else(|e| e.into_inner())
    }

    fn connection(&self) -> ConnectionManager {
        self.conn.read().unwrap_or_else(|e| e.into_inner()).clone()
    }

    /// Replace the connection (after a failed probe: a manager whose reconnection failed in a way it
    /// does not retry would otherwise stay broken).
    fn reset(&self) {
        if let Ok(m) = manager(&self.client) {
            *self.conn.write().unwrap_or_else(|e| e.into_inner()) = m;
        }
    }

    /// Note an answer (or none) from the store: the metric and one log line per change.
    fn observe(&self, op: &'static str, failure: Option<&str>) {
        let was_down = self.reach.down.swap(failure.is_some(), Ordering::AcqRel);
        let mut since = self.reach.since.lock().unwrap_or_else(|e| e.into_inner());
        match (was_down, failure) {
            (false, Some(reason)) => {
                *since = Some(Instant::now());
                metrics::record_store_up(false);
                tracing::warn!(store = %self.url, op, reason, "scene store unreachable: scene_id requests and the scene RPCs answer UNAVAILABLE until it is back");
            }
            (true, None) => {
                let down_s = since.take().map_or(0.0, |t| t.elapsed().as_secs_f64());
                metrics::record_store_up(true);
                tracing::info!(store = %self.url, down_s, "scene store reachable again");
            }
            _ => {}
        }
        if failure.is_some() {
            metrics::record_store_error(op);
        }
    }

    /// Run one script, bounded by [`OP_TIMEOUT`]; any failure is `Unreachable`.
    async fn run<T: redis::FromRedisValue>(
        &self,
        op: &'static str,
        invocation: redis::ScriptInvocation<'_>,
    ) -> Result<T, ScenesError> {
        let mut conn = self.connection();
        let reason =
            match tokio::time::timeout(OP_TIMEOUT, invocation.invoke_async(&mut conn)).await {
                Ok(Ok(v)) => {
                    self.observe(op, None);
                    return Ok(v);
                }
                Ok(Err(e)) => e.to_string(),
                Err(_) => format!("no answer within {} ms", OP_TIMEOUT.as_millis()),
            };
        self.observe(op, Some(&reason));
        Err(ScenesError::Unreachable {
            store: self.url.clone(),
            op,
            reason,
        })
    }

    async fn probe(&self) {
        let mut conn = self.connection();
        let ping = redis::cmd("PING");
        let answer = tokio::time::timeout(OP_TIMEOUT, ping.query_async::<String>(&mut conn)).await;
        match answer {
            Ok(Ok(_)) => self.observe("probe", None),
            Ok(Err(e)) => {
                self.observe("probe", Some(&e.to_string()));
                self.reset();
            }
            Err(_) => {
                self.observe("probe", Some("no answer to PING"));
                self.reset();
            }
        }
    }

    /// The current version of `id`, through the cache (one round trip).
    pub async fn get(&self, id: &str) -> Result<Option<StoredScene>, ScenesError> {
        check_id(id)?;
        let known = self.cache().get(id).map(|c| c.generation.clone());
        let mut inv = self.scripts[1].prepare_invoke();
        inv.key(self.scene_key(id))
            .arg(known.as_deref().unwrap_or(""));
        let answer: Vec<String> = self.run("get", inv).await?;
        let (version, generation) = match answer.as_slice() {
            [] => {
                self.cache().remove(id);
                metrics::record_scene_lookup(false);
                return Ok(None);
            }
            [v, g, ..] => (v.parse::<u64>().map_err(|e| corrupt(id, e))?, g.clone()),
            _ => return Err(corrupt(id, "a version without a generation")),
        };
        let Some(json) = answer.get(2) else {
            // Unchanged since it was cached.
            metrics::record_scene_lookup(true);
            let cached = {
                let cache = self.cache();
                cache
                    .get(id)
                    .filter(|c| c.generation == generation)
                    .map(|c| c.stored.clone())
            };
            return match cached {
                Some(c) => Ok(Some(c)),
                // Evicted between the two looks: read it whole.
                None => Box::pin(self.get(id)).await,
            };
        };
        metrics::record_scene_lookup(false);
        let parsed: SceneJson = serde_json::from_str(json).map_err(|e| corrupt(id, e))?;
        let scene = Scene::try_from(&parsed).map_err(|e| corrupt(id, e))?;
        let stored = StoredScene {
            id: id.to_string(),
            version,
            scene: Arc::new(scene),
        };
        self.remember(generation, stored.clone());
        Ok(Some(stored))
    }

    fn remember(&self, generation: String, stored: StoredScene) {
        let mut cache = self.cache();
        // Ids deleted elsewhere and never read again would stay: bound the cache by the store's bound.
        if cache.len() >= 2 * MAX_STORED {
            cache.clear();
        }
        cache.insert(stored.id.clone(), Cached { generation, stored });
    }

    /// Store `scene` as the next version of `id` (compare-and-set in one script).
    pub async fn put(&self, id: &str, scene: Scene) -> Result<(u64, usize), ScenesError> {
        check_id(id)?;
        let json = serde_json::to_string(&SceneJson::from(&scene)).map_err(|e| corrupt(id, e))?;
        let mut inv = self.scripts[0].prepare_invoke();
        inv.key(self.scene_key(id))
            .key(self.ids_key())
            .key(format!("{}:gen", self.prefix))
            .arg(id)
            .arg(json)
            .arg(scene.len())
            .arg(MAX_STORED);
        let answer: Vec<u64> = self.run("put", inv).await?;
        match answer.as_slice() {
            [0, count] => Err(StoreError::Full {
                count: *count as usize,
                max: MAX_STORED,
            }
            .into()),
            [version, count, generation] => {
                let stored = StoredScene {
                    id: id.to_string(),
                    version: *version,
                    scene: Arc::new(scene),
                };
                self.remember(generation.to_string(), stored);
                Ok((*version, *count as usize))
            }
            _ => Err(corrupt(id, "an unexpected answer to a put")),
        }
    }

    /// Remove `id`: the version removed (`None`: not stored) and the scenes stored after it.
    pub async fn delete(&self, id: &str) -> Result<(Option<u64>, usize), ScenesError> {
        check_id(id)?;
        let mut inv = self.scripts[2].prepare_invoke();
        inv.key(self.scene_key(id)).key(self.ids_key()).arg(id);
        let answer: (u64, u64) = self.run("delete", inv).await?;
        self.cache().remove(id);
        Ok(((answer.0 > 0).then_some(answer.0), answer.1 as usize))
    }

    /// Every stored scene, by id.
    pub async fn list(&self) -> Result<Vec<SceneInfo>, ScenesError> {
        let mut inv = self.scripts[3].prepare_invoke();
        inv.key(self.ids_key())
            .arg(format!("{}:scene:", self.prefix));
        let flat: Vec<String> = self.run("list", inv).await?;
        let mut out = flat
            .chunks_exact(3)
            .map(|c| {
                Ok(SceneInfo {
                    id: c[0].clone(),
                    version: c[1].parse().map_err(|e| corrupt(&c[0], e))?,
                    objects: c[2].parse().map_err(|e| corrupt(&c[0], e))?,
                })
            })
            .collect::<Result<Vec<_>, ScenesError>>()?;
        out.sort_by(|a, b| a.id.cmp(&b.id));
        Ok(out)
    }

    /// Scenes stored now (for the gauge at start; 0 when the store cannot be reached).
    pub async fn count(&self) -> usize {
        self.list().await.map_or(0, |l| l.len())
    }
}

/// Probe the store every [`PROBE_EVERY`] while it exists.
fn spawn_probe(store: Weak<SharedScenes>) {
    tokio::spawn(async move {
        loop {
            tokio::time::sleep(PROBE_EVERY).await;
            let Some(s) = store.upgrade() else { break };
            s.probe().await;
        }
    });
}
