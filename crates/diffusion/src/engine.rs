//! The shared sampler pool (DESIGN.md §3): one engine thread owns the denoiser and runs continuous
//! batching over every active request.
//!
//! Every iteration it stacks the current sample of every active request — samples at different
//! denoising steps share a batch, since the model takes a per-sample timestep — runs one denoiser call,
//! and advances each sample one step with its own ξ, endpoints and noise. Finished samples leave,
//! waiting ones join, up to `max_batch`. There is no batching window: an idle engine runs a lone
//! request at once. Requests whose caller left (the reply receiver was dropped) or whose deadline
//! passed are dropped from the queue and from the running batch. Every submitted request gets exactly
//! one answer (or its caller has gone).

use super::denoiser::{Denoiser, DenoiserError};
use super::guide::Guide;
use super::sampler::{BatchBuffers, SampleRequest, SampleState, Sampler, SeededNoise, sample_seed};
use deft_core::telemetry;
use deft_core::trajectory::Trajectory;
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};
use tokio::sync::{mpsc, oneshot, watch};

/// Engine sizing.
#[derive(Debug, Clone)]
pub struct EngineConfig {
    /// Most samples in one denoiser call.
    pub max_batch: usize,
    /// Most requests waiting to be admitted; beyond it `submit` fails at once with `QueueFull`.
    pub queue_capacity: usize,
}

impl Default for EngineConfig {
    fn default() -> Self {
        EngineConfig {
            max_batch: 64,
            queue_capacity: 256,
        }
    }
}

/// One request to the engine: `samples` independent samples of the same problem.
#[derive(Debug, Clone)]
pub struct EngineRequest {
    pub request: SampleRequest,
    pub samples: usize,
    /// Sample i uses noise seeded `sample_seed(seed, first_sample + i)`: alone or in any batch, the
    /// same result.
    pub seed: u64,
    /// Index of the first sample in the seed's sequence (0; `k` continues a request of `k` samples
    /// with the same seed: together they are the same samples as one request of all of them).
    pub first_sample: usize,
    /// Denoising steps of these samples (`None`: the sampler's); samples with different steps share
    /// a batch.
    pub steps: Option<usize>,
    /// Cost guidance of every sample's x̂0 (`None`: unguided; see [`super::guide`]). It runs on the
    /// engine thread, inside the batch loop.
    pub guide: Option<Arc<dyn Guide>>,
    pub deadline: Option<Instant>,
    /// The caller's span (usually `tracing::Span::current()`, the gRPC request's): the engine thread
    /// records the request's events in it — `queued` (taken off the queue), `batched` (its first
    /// sample joined a batch), `finished`, or `dropped` / `failed`.
    pub span: tracing::Span,
}

/// The engine's answer: the raw sampled trajectories (denormalized, times k·dt) and timings.
#[derive(Debug, Clone)]
pub struct EngineOutput {
    pub trajectories: Vec<Trajectory>,
    /// From submission until the first sample joined a batch.
    pub queue_wait: Duration,
    /// From the first sample joining a batch until the last one finished.
    pub inference: Duration,
    /// Mean batch size of the calls this request took part in.
    pub mean_batch: f64,
}

/// Transport-neutral engine errors (mapped to gRPC status codes in one place, `service::error`).
#[derive(Debug, Clone, thiserror::Error)]
pub enum EngineError {
    #[error("engine queue is full ({capacity} requests waiting)")]
    QueueFull { capacity: usize },
    #[error("deadline exceeded while {stage}")]
    DeadlineExceeded { stage: &'static str },
    #[error("the engine has stopped")]
    Stopped,
    #[error("denoiser failed: {0}")]
    Backend(#[from] DenoiserError),
    #[error("samples must be in 1..={max}, got {got}")]
    BadSampleCount { got: usize, max: usize },
    #[error("steps must be in 1..={max} (the training steps), got {got}")]
    BadSteps { got: usize, max: usize },
}

struct Job {
    req: EngineRequest,
    submitted: Instant,
    reply: oneshot::Sender<Result<EngineOutput, EngineError>>,
}

/// Counters shared with the handles (queue depth, active samples), for metrics and health.
#[derive(Debug, Default)]
pub struct EngineStats {
    pub queued: AtomicUsize,
    pub active_samples: AtomicUsize,
    pub batches: AtomicUsize,
    pub dropped: AtomicUsize,
}

/// A handle to the engine thread. Cheap to clone; the thread ends when every handle is dropped and
/// the work in flight is answered.
///
/// # Examples
///
/// One request of three samples through an engine whose denoiser predicts its input back (a
/// stand-in for the ONNX model, so that the example runs in milliseconds): every sample is answered,
/// with the request's endpoints, and the same seed gives the same samples.
///
/// ```
/// use deft_diffusion::sampler::SampleRequest;
/// use deft_diffusion::{
///     Denoiser, DenoiserBatch, DenoiserError, Engine, EngineConfig, EngineRequest, ModelCard,
///     Sampler,
/// };
/// use deft_core::{Embodiment, Robot, Task};
///
/// struct Echo(usize);
///
/// impl Denoiser for Echo {
///     fn denoise(&mut self, b: &DenoiserBatch<'_>) -> Result<Vec<f32>, DenoiserError> {
///         Ok(b.sample.to_vec())
///     }
///     fn horizon(&self) -> usize {
///         self.0
///     }
///     fn channels(&self) -> usize {
///         14
///     }
/// }
///
/// let robot = Robot::panda()?;
/// let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
///     .join("../../tests/fixtures/tiny-denoiser.json");
/// let card = ModelCard::load(&fixture, &robot)?;
/// let sampler = Sampler::from_card(&card, Some(5), None)?;
/// let engine = Engine::start(Box::new(Echo(card.horizon)), sampler, EngineConfig::default())?;
///
/// let (start, goal) = ([0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.0], [0.3, 0.2, 0.3, -1.5, 0.2, 2.0, 0.4]);
/// let request = |seed| EngineRequest {
///     request: SampleRequest {
///         start,
///         goal,
///         embodiment: Embodiment::nominal(&robot.limits),
///         task: Task::Unconstrained,
///     },
///     samples: 3,
///     seed,
///     steps: None,
///     guide: None,
///     first_sample: 0,
///     deadline: None,
///     span: tracing::Span::none(),
/// };
/// let out = engine.sample_blocking(request(7))?;
/// assert_eq!(out.trajectories.len(), 3);
/// for t in &out.trajectories {
///     assert_eq!(t.positions.len(), card.horizon);
///     let (first, last) = (t.positions[0], t.positions[card.horizon - 1]);
///     for j in 0..7 {
///         assert!((first[j] - start[j]).abs() < 1e-5 && (last[j] - goal[j]).abs() < 1e-5);
///     }
/// }
/// let again = engine.sample_blocking(request(7))?;
/// assert_eq!(again.trajectories[2].positions, out.trajectories[2].positions);
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Clone)]
pub struct Engine {
    tx: mpsc::Sender<Job>,
    /// Consecutive failed denoiser calls (0 after a success), published by the engine thread.
    failures: watch::Receiver<usize>,
    stats: Arc<EngineStats>,
    sampler: Arc<Sampler>,
    config: EngineConfig,
}

/// Most samples one request may ask for.
pub const MAX_SAMPLES_PER_REQUEST: usize = 256;

impl Engine {
    /// Start the engine thread, which takes ownership of the denoiser.
    pub fn start(
        denoiser: Box<dyn Denoiser>,
        sampler: Sampler,
        config: EngineConfig,
    ) -> std::io::Result<Engine> {
        let (tx, rx) = mpsc::channel(config.queue_capacity.max(1));
        let (failures_tx, failures) = watch::channel(0);
        let stats = Arc::new(EngineStats::default());
        let sampler = Arc::new(sampler);
        let worker = Worker {
            denoiser,
            sampler: sampler.clone(),
            max_batch: config.max_batch.max(1),
            rx,
            failures: failures_tx,
            stats: stats.clone(),
            active: Vec::new(),
            jobs: Vec::new(),
            next_id: 0,
            partial: VecDeque::new(),
            buf: BatchBuffers::default(),
        };
        std::thread::Builder::new()
            .name("deft-engine".into())
            .spawn(move || worker.run())?;
        Ok(Engine {
            tx,
            failures,
            stats,
            sampler,
            config,
        })
    }

    /// The sampler (schedule, horizon, normalization) the engine runs.
    pub fn sampler(&self) -> &Sampler {
        &self.sampler
    }

    pub fn config(&self) -> &EngineConfig {
        &self.config
    }

    pub fn stats(&self) -> &EngineStats {
        &self.stats
    }

    /// The number of consecutive failed denoiser calls (0 after any success), changed by the engine
    /// thread before it answers the requests of the call: what the server's health follows.
    pub fn consecutive_failures(&self) -> watch::Receiver<usize> {
        self.failures.clone()
    }

    /// Queue a request; fails at once when the queue is full. The receiver yields the one answer;
    /// dropping it tells the engine the caller has left.
    pub fn submit(
        &self,
        req: EngineRequest,
    ) -> Result<oneshot::Receiver<Result<EngineOutput, EngineError>>, EngineError> {
        if req.samples == 0 || req.samples > MAX_SAMPLES_PER_REQUEST {
            return Err(EngineError::BadSampleCount {
                got: req.samples,
                max: MAX_SAMPLES_PER_REQUEST,
            });
        }
        let max_steps = self.sampler.schedule.num_train_timesteps();
        if let Some(k) = req.steps
            && (k == 0 || k > max_steps)
        {
            return Err(EngineError::BadSteps {
                got: k,
                max: max_steps,
            });
        }
        let (reply, rx) = oneshot::channel();
        let job = Job {
            req,
            submitted: Instant::now(),
            reply,
        };
        self.stats.queued.fetch_add(1, Ordering::Relaxed);
        match self.tx.try_send(job) {
            Ok(()) => Ok(rx),
            Err(e) => {
                self.stats.queued.fetch_sub(1, Ordering::Relaxed);
                Err(match e {
                    mpsc::error::TrySendError::Full(_) => EngineError::QueueFull {
                        capacity: self.config.queue_capacity,
                    },
                    mpsc::error::TrySendError::Closed(_) => EngineError::Stopped,
                })
            }
        }
    }

    /// Submit and wait for the answer (or the deadline).
    pub async fn sample(&self, req: EngineRequest) -> Result<EngineOutput, EngineError> {
        let deadline = req.deadline;
        let rx = self.submit(req)?;
        let wait = async { rx.await.unwrap_or(Err(EngineError::Stopped)) };
        match deadline {
            Some(d) => tokio::time::timeout_at(d.into(), wait)
                .await
                .unwrap_or(Err(EngineError::DeadlineExceeded { stage: "sampling" })),
            None => wait.await,
        }
    }

    /// Blocking variant for command-line use (not inside an async runtime).
    pub fn sample_blocking(&self, req: EngineRequest) -> Result<EngineOutput, EngineError> {
        let rx = self.submit(req)?;
        rx.blocking_recv().unwrap_or(Err(EngineError::Stopped))
    }
}

/// A request admitted into the running batch.
struct ActiveJob {
    id: u64,
    job: Job,
    done: Vec<Option<Trajectory>>,
    remaining: usize,
    admitted: Option<Instant>,
    batch_sum: usize,
    calls: usize,
}

struct ActiveSample {
    job: u64,
    index: usize,
    state: SampleState,
}

struct Worker {
    denoiser: Box<dyn Denoiser>,
    sampler: Arc<Sampler>,
    max_batch: usize,
    rx: mpsc::Receiver<Job>,
    failures: watch::Sender<usize>,
    stats: Arc<EngineStats>,
    active: Vec<ActiveSample>,
    jobs: Vec<ActiveJob>,
    next_id: u64,
    /// Samples of admitted jobs not yet in the batch (job id, sample index), FIFO.
    partial: VecDeque<(u64, usize)>,
    buf: BatchBuffers,
}

impl Worker {
    fn run(mut self) {
        loop {
            if self.active.is_empty() && self.partial.is_empty() {
                // Idle: block until a request arrives (or every handle is gone).
                match self.rx.blocking_recv() {
                    Some(job) => self.accept(job),
                    None => return,
                }
            }
            self.admit();
            self.drop_abandoned();
            if self.active.is_empty() {
                continue;
            }
            self.step();
        }
    }

    /// Take a job off the channel into the admitted set (or answer it at once if it is stale).
    fn accept(&mut self, job: Job) {
        // `deft_queue_depth` is this count, published by whoever renders the metrics (the service's
        // scrape): set here on every change, two changes racing could publish in the wrong order.
        self.stats.queued.fetch_sub(1, Ordering::Relaxed);
        let span = &job.req.span;
        if job.reply.is_closed() {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
            tracing::debug!(parent: span, reason = "caller left", "dropped");
            return;
        }
        if job.req.deadline.is_some_and(|d| Instant::now() >= d) {
            self.stats.dropped.fetch_add(1, Ordering::Relaxed);
            tracing::debug!(parent: span, reason = "deadline passed in the queue", "dropped");
            let _ = job
                .reply
                .send(Err(EngineError::DeadlineExceeded { stage: "queued" }));
            return;
        }
        let waited = job.submitted.elapsed();
        tracing::debug!(
            parent: span,
            samples = job.req.samples,
            queued_ms = waited.as_secs_f64() * 1e3,
            "queued"
        );
        metrics::histogram!(telemetry::QUEUE_WAIT_SECONDS).record(waited.as_secs_f64());
        let id = self.next_id;
        self.next_id += 1;
        let n = job.req.samples;
        self.partial.extend((0..n).map(|i| (id, i)));
        self.jobs.push(ActiveJob {
            id,
            job,
            done: vec![None; n],
            remaining: n,
            admitted: None,
            batch_sum: 0,
            calls: 0,
        });
    }

    /// Fill the batch: pending samples first, then new jobs from the queue.
    fn admit(&mut self) {
        loop {
            while self.active.len() < self.max_batch {
                let Some((id, index)) = self.partial.pop_front() else {
                    break;
                };
                let Some(job) = self.jobs.iter_mut().find(|j| j.id == id) else {
                    continue;
                };
                if job.admitted.is_none() {
                    job.admitted = Some(Instant::now());
                    tracing::debug!(
                        parent: &job.job.req.span,
                        batch = self.active.len() + 1,
                        "batched"
                    );
                }
                let global = (job.job.req.first_sample + index) as u64;
                let noise = Box::new(SeededNoise::new(sample_seed(job.job.req.seed, global)));
                let request = &job.job.req.request;
                let mut state = match job.job.req.steps {
                    // `submit` checked the steps; a failure here falls back to the sampler's.
                    Some(k) => match self.sampler.start_with_steps(request, noise, k) {
                        Ok(s) => s,
                        Err(_) => self.sampler.start(
                            request,
                            Box::new(SeededNoise::new(sample_seed(job.job.req.seed, global))),
                        ),
                    },
                    None => self.sampler.start(request, noise),
                };
                state.set_guide(job.job.req.guide.clone());
                self.active.push(ActiveSample {
                    job: id,
                    index,
                    state,
                });
            }
            if self.active.len() >= self.max_batch || !self.partial.is_empty() {
                break;
            }
            match self.rx.try_recv() {
                Ok(job) => self.accept(job),
                Err(_) => break,
            }
        }
        self.stats
            .active_samples
            .store(self.active.len(), Ordering::Relaxed);
    }

    /// Remove the samples of jobs whose caller left or whose deadline passed; the late ones are
    /// answered `DeadlineExceeded`.
    fn drop_abandoned(&mut self) {
        let now = Instant::now();
        let abandoned =
            |j: &ActiveJob| j.job.reply.is_closed() || j.job.req.deadline.is_some_and(|d| now >= d);
        if !self.jobs.iter().any(abandoned) {
            return;
        }
        let (gone, kept): (Vec<_>, Vec<_>) = std::mem::take(&mut self.jobs)
            .into_iter()
            .partition(abandoned);
        self.jobs = kept;
        let ids: Vec<u64> = gone.iter().map(|j| j.id).collect();
        self.stats.dropped.fetch_add(gone.len(), Ordering::Relaxed);
        self.active.retain(|s| !ids.contains(&s.job));
        self.partial.retain(|(id, _)| !ids.contains(id));
        self.stats
            .active_samples
            .store(self.active.len(), Ordering::Relaxed);
        for j in gone {
            tracing::debug!(parent: &j.job.req.span, reason = "caller left or deadline passed", "dropped");
            // A caller who left has dropped the receiver: the send fails harmlessly.
            let _ = j
                .job
                .reply
                .send(Err(EngineError::DeadlineExceeded { stage: "sampling" }));
        }
    }

    fn step(&mut self) {
        let batch = self.active.len();
        let started = Instant::now();
        let result = {
            let mut refs: Vec<&mut SampleState> =
                self.active.iter_mut().map(|s| &mut s.state).collect();
            self.sampler
                .step_batch(self.denoiser.as_mut(), &mut refs, &mut self.buf)
        };
        metrics::histogram!(telemetry::DENOISER_RUN_SECONDS)
            .record(started.elapsed().as_secs_f64());
        metrics::histogram!(telemetry::BATCH_SIZE).record(batch as f64);
        self.stats.batches.fetch_add(1, Ordering::Relaxed);
        if result.is_ok() {
            self.failures.send_if_modified(|n| std::mem::take(n) != 0);
        } else {
            self.failures.send_modify(|n| *n += 1);
        }
        if let Err(e) = result {
            // A backend failure fails every request in the batch; the engine keeps serving.
            let ids: Vec<u64> = self.active.iter().map(|s| s.job).collect();
            self.active.clear();
            self.stats.active_samples.store(0, Ordering::Relaxed);
            let err = EngineError::Backend(e);
            let (failed, kept): (Vec<_>, Vec<_>) = std::mem::take(&mut self.jobs)
                .into_iter()
                .partition(|j| ids.contains(&j.id));
            self.jobs = kept;
            self.partial.retain(|(id, _)| !ids.contains(id));
            for j in failed {
                tracing::debug!(parent: &j.job.req.span, error = %err, "failed");
                let _ = j.job.reply.send(Err(err.clone()));
            }
            return;
        }
        for s in &self.active {
            if let Some(j) = self.jobs.iter_mut().find(|j| j.id == s.job) {
                j.batch_sum += batch;
                j.calls += 1;
            }
        }
        // Finished samples leave the batch.
        let sampler = self.sampler.clone();
        let mut i = 0;
        while i < self.active.len() {
            if sampler.is_done(&self.active[i].state) {
                let s = self.active.swap_remove(i);
                if let Some(j) = self.jobs.iter_mut().find(|j| j.id == s.job) {
                    j.done[s.index] = Some(sampler.trajectory(&s.state));
                    j.remaining -= 1;
                }
            } else {
                i += 1;
            }
        }
        // Keep the batch order stable (oldest first) so that results do not depend on timing.
        self.active.sort_by_key(|s| (s.job, s.index));
        // Published before the replies go out, so that a scrape after a reply never counts the
        // finished samples.
        self.stats
            .active_samples
            .store(self.active.len(), Ordering::Relaxed);
        let (finished, running): (Vec<_>, Vec<_>) = std::mem::take(&mut self.jobs)
            .into_iter()
            .partition(|j| j.remaining == 0);
        self.jobs = running;
        for j in finished {
            let ActiveJob {
                job,
                done,
                admitted,
                batch_sum,
                calls,
                ..
            } = j;
            let admitted = admitted.unwrap_or(job.submitted);
            let out = EngineOutput {
                trajectories: done.into_iter().flatten().collect(),
                queue_wait: admitted.duration_since(job.submitted),
                inference: admitted.elapsed(),
                mean_batch: batch_sum as f64 / calls.max(1) as f64,
            };
            tracing::debug!(
                parent: &job.req.span,
                inference_ms = out.inference.as_secs_f64() * 1e3,
                denoiser_calls = calls,
                mean_batch = out.mean_batch,
                "finished"
            );
            let _ = job.reply.send(Ok(out));
        }
    }
}
