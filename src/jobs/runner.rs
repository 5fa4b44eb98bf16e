//! The job runner (docs/design.md §5.4): workers claim jobs with a lease, a heartbeat renews it and
//! writes progress, the numerical work runs on a blocking thread with a cancel flag, and on
//! shutdown running jobs are handed back to the queue.
use super::spec::JobSpec;
use super::work::{JobWork, WorkArtifact, WorkError, WorkOutput};
use crate::store::{
    JobKind, JobOutcome, JobRecord, JobStatus, MapRef, NewArtifact, NewMomentField, NewPolicy,
    PolicyVersion, Progress, Store, StoreError,
};
use causalnav_core::pipeline::SupportFeature;
use causalnav_core::terrain::ElevationMap;
use causalnav_core::CancelFlag;
use std::sync::atomic::{AtomicBool, AtomicU8, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tokio::sync::{broadcast, Notify};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;
use uuid::Uuid;

/// How a runner claims and supervises jobs.
#[derive(Debug, Clone, PartialEq)]
pub struct RunnerConfig {
    /// This process's name in `lease_owner` (unique per process).
    pub owner: String,
    /// Jobs run at once by this process.
    pub workers: usize,
    /// A lease lasts this long unless renewed; a dead worker's job is reclaimed after it.
    pub lease: Duration,
    /// The lease is renewed at least this often (well under `lease`).
    pub heartbeat: Duration,
    /// Progress reaches the job row at most this often.
    pub progress_interval: Duration,
    /// An idle worker looks for claimable jobs this often (a local submit wakes it at once).
    pub poll_interval: Duration,
    /// A job whose lease expired this many times is failed instead of reclaimed.
    pub max_attempts: u32,
    /// On shutdown, wait this long for running work to see the cancel flag before handing back.
    pub shutdown_grace: Duration,
}

impl RunnerConfig {
    /// Defaults with a lease of `lease`: heartbeat at a third of it.
    pub fn with_lease(lease: Duration) -> Self {
        Self {
            lease,
            heartbeat: lease / 3,
            ..Self::default()
        }
    }
}

impl Default for RunnerConfig {
    fn default() -> Self {
        let host = std::env::var("HOSTNAME").unwrap_or_else(|_| "host".into());
        let tag = Uuid::new_v4().simple().to_string();
        Self {
            owner: format!("{host}:{}:{}", std::process::id(), &tag[..8]),
            workers: 1,
            lease: Duration::from_secs(30),
            heartbeat: Duration::from_secs(10),
            progress_interval: Duration::from_millis(250),
            poll_interval: Duration::from_millis(500),
            max_attempts: 3,
            shutdown_grace: Duration::from_secs(10),
        }
    }
}

/// Something a runner did, for metrics and for refreshing the in-process policy cache.
#[derive(Debug, Clone, PartialEq)]
pub enum JobEvent {
    /// A worker claimed a job.
    Started {
        /// The job.
        id: Uuid,
        /// Its kind.
        kind: JobKind,
    },
    /// A job reached a terminal status on this process.
    Finished {
        /// The job.
        id: Uuid,
        /// Its kind.
        kind: JobKind,
        /// Succeeded, failed or cancelled.
        status: JobStatus,
        /// Wall time of this run (claim to finish).
        seconds: f64,
    },
    /// A plan job published a policy version (the name now points at it).
    Published {
        /// The policy name.
        name: String,
        /// The new version.
        version: PolicyVersion,
    },
}

/// Wakes an idle worker of the local runner (call after enqueueing a job).
#[derive(Debug, Clone, Default)]
pub struct JobWaker(Arc<Notify>);

impl JobWaker {
    /// Wake one idle worker so it claims without waiting for the next poll.
    pub fn wake(&self) {
        self.0.notify_one();
    }
}

/// A started runner.
#[derive(Debug)]
pub struct RunnerHandle {
    token: CancellationToken,
    waker: JobWaker,
    events: broadcast::Sender<JobEvent>,
    workers: Vec<JoinHandle<()>>,
}

impl RunnerHandle {
    /// Events from now on.
    pub fn events(&self) -> broadcast::Receiver<JobEvent> {
        self.events.subscribe()
    }

    /// A waker for `jobs::submit` callers in this process.
    pub fn waker(&self) -> JobWaker {
        self.waker.clone()
    }

    /// Stop claiming, cancel running work, hand running jobs back to the queue, and return
    /// when every worker has stopped.
    pub async fn shutdown(self) {
        self.token.cancel();
        for w in self.workers {
            if let Err(e) = w.await {
                tracing::error!(error = %e, "job worker task ended abnormally");
            }
        }
    }
}

/// Starts job workers.
pub struct Runner;

impl Runner {
    /// Start `config.workers` workers that claim jobs from `store` and run them with `work`.
    pub fn start(
        store: Arc<dyn Store>,
        work: Arc<dyn JobWork>,
        config: RunnerConfig,
    ) -> RunnerHandle {
        Self::start_with_waker(store, work, config, JobWaker::default())
    }

    /// As `start`, with a waker created beforehand (so an API core can hold it first).
    pub fn start_with_waker(
        store: Arc<dyn Store>,
        work: Arc<dyn JobWork>,
        config: RunnerConfig,
        waker: JobWaker,
    ) -> RunnerHandle {
        let token = CancellationToken::new();
        let (events, _) = broadcast::channel(256);
        let config = Arc::new(config);
        let workers = (0..config.workers.max(1))
            .map(|_| {
                let w = Worker {
                    store: store.clone(),
                    work: work.clone(),
                    config: config.clone(),
                    token: token.clone(),
                    wake: waker.0.clone(),
                    events: events.clone(),
                };
                tokio::spawn(w.run())
            })
            .collect();
        RunnerHandle {
            token,
            waker,
            events,
            workers,
        }
    }
}

/// Why the cancel flag was raised; the first reason wins.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
enum StopReason {
    None = 0,
    User = 1,
    Shutdown = 2,
    LeaseLost = 3,
}

/// Shared between the async supervisor, the heartbeat and the blocking work.
struct JobControl {
    /// What the blocking work polls: the bridge from the async side's reasons to the core.
    cancel: CancelFlag,
    reason: AtomicU8,
    progress: Mutex<Progress>,
    dirty: AtomicBool,
}

impl JobControl {
    fn new() -> Self {
        Self {
            cancel: CancelFlag::new(),
            reason: AtomicU8::new(StopReason::None as u8),
            progress: Mutex::new(Progress {
                stage: "claimed".into(),
                fraction: 0.0,
            }),
            dirty: AtomicBool::new(false),
        }
    }

    fn stop(&self, reason: StopReason) {
        let _ = self.reason.compare_exchange(
            StopReason::None as u8,
            reason as u8,
            Ordering::SeqCst,
            Ordering::SeqCst,
        );
        self.cancel.cancel();
    }

    fn reason(&self) -> StopReason {
        match self.reason.load(Ordering::SeqCst) {
            1 => StopReason::User,
            2 => StopReason::Shutdown,
            3 => StopReason::LeaseLost,
            _ => StopReason::None,
        }
    }

    /// Record progress; the fraction never goes down, so pollers see it rise.
    fn set_progress(&self, stage: &str, fraction: f64) {
        // A poisoned lock only means a panicking progress call; the value is still usable.
        let mut p = self.progress.lock().unwrap_or_else(|e| e.into_inner());
        if p.stage != stage {
            p.stage = stage.to_string();
        }
        let f = if fraction.is_finite() {
            fraction.clamp(0.0, 1.0)
        } else {
            p.fraction
        };
        p.fraction = p.fraction.max(f);
        self.dirty.store(true, Ordering::Release);
    }

    fn progress(&self) -> Progress {
        self.progress
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
}

struct Worker {
    store: Arc<dyn Store>,
    work: Arc<dyn JobWork>,
    config: Arc<RunnerConfig>,
    token: CancellationToken,
    wake: Arc<Notify>,
    events: broadcast::Sender<JobEvent>,
}

impl Worker {
    async fn run(self) {
        let c = &self.config;
        while !self.token.is_cancelled() {
            match self
                .store
                .claim_job(&c.owner, c.lease, c.max_attempts)
                .await
            {
                Ok(Some(job)) => self.run_job(job).await,
                Ok(None) => self.idle().await,
                Err(e) => {
                    tracing::warn!(error = %e, "claiming a job failed; retrying");
                    self.idle().await;
                }
            }
        }
    }

    async fn idle(&self) {
        tokio::select! {
            _ = self.token.cancelled() => {}
            _ = self.wake.notified() => {}
            _ = tokio::time::sleep(self.config.poll_interval) => {}
        }
    }

    async fn run_job(&self, job: JobRecord) {
        let started = Instant::now();
        let (id, kind) = (job.id, job.kind);
        let _ = self.events.send(JobEvent::Started { id, kind });
        tracing::info!(job = %id, kind = kind.as_str(), attempt = job.attempts, "job claimed");
        if job.cancel_requested {
            self.finish(id, kind, JobOutcome::Cancelled, started).await;
            return;
        }
        let spec = match JobSpec::from_json(&job.spec) {
            Ok(s) => s,
            Err(e) => {
                let outcome = JobOutcome::Failed {
                    error: e.to_string(),
                };
                self.finish(id, kind, outcome, started).await;
                return;
            }
        };
        let control = Arc::new(JobControl::new());
        control.set_progress("loading", 0.0);
        let beat_stop = CancellationToken::new();
        let beat = tokio::spawn(heartbeat(
            self.store.clone(),
            id,
            self.config.clone(),
            control.clone(),
            beat_stop.clone(),
        ));
        let result = self.execute(id, spec.clone(), control.clone()).await;
        beat_stop.cancel();
        if let Err(e) = beat.await {
            tracing::error!(job = %id, error = %e, "heartbeat task ended abnormally");
        }
        let reason = control.reason();
        let outcome = match result {
            _ if reason == StopReason::LeaseLost => {
                tracing::warn!(job = %id, "lease lost; abandoning the job to its new owner");
                return;
            }
            Execution::Abandoned | Execution::Done(Err(WorkError::Cancelled))
                if reason == StopReason::Shutdown =>
            {
                self.hand_back(id).await;
                return;
            }
            Execution::Abandoned => {
                self.hand_back(id).await;
                return;
            }
            Execution::Done(Err(WorkError::Cancelled)) => JobOutcome::Cancelled,
            Execution::Done(Err(e)) => JobOutcome::Failed {
                error: e.to_string(),
            },
            Execution::Done(Ok(out)) => match artifact_for(id, &spec, out) {
                Ok(outcome) => outcome,
                Err(error) => JobOutcome::Failed { error },
            },
        };
        self.finish(id, kind, outcome, started).await;
    }

    /// A map version by its pinned reference (`name@version`).
    async fn load_map(&self, pinned: &str) -> Result<ElevationMap, String> {
        let r = MapRef::parse(pinned)?;
        self.store.load_map_ref(&r).await.map_err(|e| e.to_string())
    }

    /// Load the dataset and run the work off the runtime; on shutdown raise the cancel flag
    /// and give the work `shutdown_grace` to notice.
    async fn execute(&self, id: Uuid, spec: JobSpec, control: Arc<JobControl>) -> Execution {
        let data = tokio::select! {
            d = self.store.load_dataset(spec.dataset()) => d,
            _ = self.token.cancelled() => return Execution::Abandoned,
        };
        let data = match data {
            Ok(d) if d.len == 0 => {
                return Execution::Done(Err(WorkError::Failed(format!(
                    "dataset `{}` has no transitions",
                    spec.dataset()
                ))))
            }
            Ok(d) => Arc::new(d),
            Err(e) => {
                return Execution::Done(Err(WorkError::Failed(format!(
                    "loading dataset `{}`: {e}",
                    spec.dataset()
                ))))
            }
        };
        // The dataset's pinned map, when the job derives supporting-state features from it.
        let map = match (spec.feature(), data.schema.map.as_deref()) {
            (SupportFeature::Map { .. }, Some(pinned)) => match self.load_map(pinned).await {
                Ok(m) => Some(Arc::new(m)),
                Err(e) => {
                    return Execution::Done(Err(WorkError::Failed(format!(
                        "loading map `{pinned}`: {e}"
                    ))))
                }
            },
            _ => None,
        };
        let work = self.work.clone();
        let ctl = control.clone();
        let mut task = tokio::task::spawn_blocking(move || {
            let progress = |stage: &str, f: f64| ctl.set_progress(stage, f);
            work.run(id, &spec, data, map, &progress, &ctl.cancel)
        });
        let joined = tokio::select! {
            r = &mut task => r,
            _ = self.token.cancelled() => {
                control.stop(StopReason::Shutdown);
                match tokio::time::timeout(self.config.shutdown_grace, &mut task).await {
                    Ok(r) => r,
                    // The blocking thread keeps running until it checks the flag; its result
                    // is discarded and the job goes back to the queue.
                    Err(_) => return Execution::Abandoned,
                }
            }
        };
        match joined {
            Ok(r) => Execution::Done(r),
            Err(e) => Execution::Done(Err(WorkError::Failed(format!(
                "the job's work panicked: {e}"
            )))),
        }
    }

    async fn hand_back(&self, id: Uuid) {
        match self.store.hand_back(id, &self.config.owner).await {
            Ok(()) => tracing::info!(job = %id, "job handed back to the queue"),
            Err(e) => {
                tracing::warn!(job = %id, error = %e, "handing the job back failed; its lease will expire")
            }
        }
    }

    async fn finish(&self, id: Uuid, kind: JobKind, outcome: JobOutcome, started: Instant) {
        // A transient store failure is retried briefly; after that the lease expires and the
        // job is reclaimed, which re-runs it (bounded by `max_attempts`).
        let mut delay = Duration::from_millis(100);
        for attempt in 1..=4 {
            match self
                .store
                .finish_job(id, &self.config.owner, outcome.clone())
                .await
            {
                Ok(record) => {
                    let seconds = started.elapsed().as_secs_f64();
                    tracing::info!(job = %id, status = record.status.as_str(), seconds, "job finished");
                    let _ = self.events.send(JobEvent::Finished {
                        id,
                        kind,
                        status: record.status,
                        seconds,
                    });
                    if let Some(crate::store::ArtifactRef::Policy { name, version }) =
                        record.artifact
                    {
                        let _ = self.events.send(JobEvent::Published { name, version });
                    }
                    return;
                }
                Err(StoreError::LeaseLost { .. }) => {
                    tracing::warn!(job = %id, "lease lost before the job finished; result dropped");
                    return;
                }
                Err(e) => {
                    tracing::warn!(job = %id, attempt, error = %e, "recording the job's end failed");
                    tokio::time::sleep(delay).await;
                    delay *= 2;
                }
            }
        }
    }
}

/// How running the work ended.
enum Execution {
    /// The work returned (or panicked, as a `Failed`).
    Done(Result<WorkOutput, WorkError>),
    /// Shutdown came first and the work did not stop within the grace period.
    Abandoned,
}

/// The store outcome for a work output: the artifact named and attributed for this job.
fn artifact_for(id: Uuid, spec: &JobSpec, out: WorkOutput) -> Result<JobOutcome, String> {
    let artifact = match (out.artifact, spec) {
        (WorkArtifact::Policy { blob, settings }, JobSpec::Plan(p)) => {
            NewArtifact::Policy(NewPolicy {
                name: p.publish_as.clone(),
                blob,
                settings,
                dataset: p.dataset,
                job: Some(id),
            })
        }
        (WorkArtifact::MomentField { .. }, JobSpec::Plan(_)) => {
            return Err("a plan job's work returned a moment field, not a policy".into())
        }
        (WorkArtifact::Policy { .. }, JobSpec::Estimate(_)) => {
            return Err("an estimate job's work returned a policy, not a moment field".into())
        }
        (
            WorkArtifact::MomentField {
                points,
                settings,
                field,
            },
            JobSpec::Estimate(e),
        ) => NewArtifact::MomentField(NewMomentField {
            dataset: e.dataset,
            job: Some(id),
            points,
            settings,
            field: *field,
        }),
    };
    Ok(JobOutcome::Succeeded {
        result: out.result,
        artifact: Some(artifact),
    })
}

/// Renew the lease and write progress until stopped; raise the cancel flag when a user asks
/// or the lease is lost.
async fn heartbeat(
    store: Arc<dyn Store>,
    id: Uuid,
    config: Arc<RunnerConfig>,
    control: Arc<JobControl>,
    stop: CancellationToken,
) {
    let mut tick = tokio::time::interval(config.progress_interval);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let mut last_ok = Instant::now();
    let mut last_write = Instant::now();
    loop {
        tokio::select! {
            _ = stop.cancelled() => break,
            _ = tick.tick() => {}
        }
        let dirty = control.dirty.swap(false, Ordering::AcqRel);
        if !dirty && last_write.elapsed() < config.heartbeat {
            continue;
        }
        let progress = dirty.then(|| control.progress());
        match store
            .renew_lease(id, &config.owner, config.lease, progress.as_ref())
            .await
        {
            Ok(state) => {
                last_ok = Instant::now();
                last_write = last_ok;
                if state.cancel_requested {
                    control.stop(StopReason::User);
                }
            }
            Err(StoreError::LeaseLost { .. }) => {
                control.stop(StopReason::LeaseLost);
                break;
            }
            Err(e) => {
                if dirty {
                    control.dirty.store(true, Ordering::Release);
                }
                tracing::warn!(job = %id, error = %e, "renewing the lease failed");
                // Past the lease another worker may already have reclaimed the job.
                if last_ok.elapsed() >= config.lease {
                    control.stop(StopReason::LeaseLost);
                    break;
                }
            }
        }
    }
}
