//! A rolling restart of two `causalnav serve` processes on one PostgreSQL database (docs/design.md
//! §5.2 retries, §5.4 jobs): each replica in turn gets SIGTERM and a new process takes its place
//! while robots keep querying and jobs keep running. A client that retries `UNAVAILABLE` on the
//! other replica, as the design documents, sees no failed request, and every job publishes
//! exactly once. Needs `TEST_DATABASE_URL` (`.ci/run` sets it); otherwise prints a skip line.
use crate::common;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use causalnav::proto::planner_client::PlannerClient;
use causalnav::proto::ActionRequest;
use common::*;
use reqwest::StatusCode;
use tonic::transport::Channel;

/// The replicas' gRPC addresses as a load balancer would hold them, and a channel per address.
#[derive(Default)]
struct Endpoints {
    urls: Mutex<Vec<String>>,
    channels: Mutex<HashMap<String, Channel>>,
}

impl Endpoints {
    fn set(&self, urls: Vec<String>) {
        *self.urls.lock().unwrap() = urls;
    }

    /// The `k`-th replica's channel (round robin over the current list).
    fn channel(&self, k: usize) -> Channel {
        let urls = self.urls.lock().unwrap();
        let url = urls[k % urls.len()].clone();
        self.channels
            .lock()
            .unwrap()
            .entry(url.clone())
            .or_insert_with(|| Channel::from_shared(url).unwrap().connect_lazy())
            .clone()
    }
}

/// The documented retry policy (docs/design.md §5.2): `UNAVAILABLE`, and `CANCELLED` (what
/// tonic reports when a draining replica closes the connection under a call it had not yet
/// answered), are retried on the next replica, up to 10 attempts 50 ms apart; any other error
/// is a failure.
async fn get_action_with_retry(endpoints: &Endpoints, caller: usize) -> Result<(), String> {
    let mut last = String::new();
    for attempt in 0..10 {
        let mut client = PlannerClient::new(endpoints.channel(caller + attempt));
        let request = ActionRequest {
            policy: "shared".into(),
            state: vec![0.5, -0.5],
            feature: vec![0.7],
            request_id: String::new(),
        };
        match client.get_action(with_token(request, ROBOT)).await {
            Ok(_) => return Ok(()),
            Err(s) if matches!(s.code(), tonic::Code::Unavailable | tonic::Code::Cancelled) => {
                last = s.to_string();
                tokio::time::sleep(Duration::from_millis(50)).await;
            }
            Err(s) => return Err(s.to_string()),
        }
    }
    Err(format!("still failing after 10 attempts: {last}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rolling_restart_under_load_fails_no_request_and_loses_no_job() {
    let Some(pg) =
        PgSchema::create("a_rolling_restart_under_load_fails_no_request_and_loses_no_job").await
    else {
        return;
    };
    let flags = ["--lease-seconds", "3", "--shutdown-grace-seconds", "10"];
    let mut a = ServeProcess::spawn(&pg.url, &flags);
    let mut b = ServeProcess::spawn(&pg.url, &flags);
    let dataset = a.rest.create_dataset().await;
    let (s, up) = b
        .rest
        .upload(&dataset, NDJSON, ndjson(&transitions(300, 52)), None)
        .await;
    assert_eq!(s, StatusCode::CREATED, "{up}");
    let first = a
        .rest
        .submit(&plan_spec(&dataset, "shared", 49, "-(x*x + y*y)"))
        .await;
    a.rest.wait_job(&first, Duration::from_secs(300)).await;

    let endpoints = Arc::new(Endpoints::default());
    endpoints.set(vec![a.grpc.clone(), b.grpc.clone()]);
    let stop = Arc::new(AtomicBool::new(false));
    let answered = Arc::new(AtomicU64::new(0));
    let mut callers = Vec::new();
    for caller in 0..8 {
        let (endpoints, stop, answered) = (endpoints.clone(), stop.clone(), answered.clone());
        callers.push(tokio::spawn(async move {
            let mut failures = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                match get_action_with_retry(&endpoints, caller).await {
                    Ok(()) => {
                        answered.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(e) => failures.push(e),
                }
            }
            failures
        }));
    }

    // Jobs on each replica just before it is replaced; one of them is running at its SIGTERM,
    // so it either finishes in the drain or is handed back and finished elsewhere, once.
    let mut jobs = vec![first];
    for replica in [0, 1] {
        let rest = if replica == 0 { &a.rest } else { &b.rest };
        let mut submitted = Vec::new();
        for _ in 0..2 {
            submitted.push(
                rest.submit(&plan_spec(&dataset, "shared", 6400, "-(x*x + y*y)"))
                    .await,
            );
        }
        rest.wait_running(&submitted[0], Duration::from_secs(60))
            .await;
        jobs.extend(submitted);
        let before = answered.load(Ordering::Relaxed);
        let old = if replica == 0 {
            std::mem::replace(&mut a, ServeProcess::spawn(&pg.url, &flags))
        } else {
            std::mem::replace(&mut b, ServeProcess::spawn(&pg.url, &flags))
        };
        // The new process is up; the old one drains and exits cleanly.
        endpoints.set(vec![a.grpc.clone(), b.grpc.clone(), old.grpc.clone()]);
        assert_eq!(
            old.terminate().code(),
            Some(0),
            "replica {replica} exits cleanly"
        );
        endpoints.set(vec![a.grpc.clone(), b.grpc.clone()]);
        eventually_every(
            "queries to go on after the restart",
            Duration::from_secs(30),
            Duration::from_millis(20),
            || {
                let answered = answered.clone();
                async move { (answered.load(Ordering::Relaxed) > before + 100).then_some(()) }
            },
        )
        .await;
    }
    stop.store(true, Ordering::Relaxed);
    let mut failures = Vec::new();
    for c in callers {
        failures.extend(c.await.unwrap());
    }
    assert!(
        failures.is_empty(),
        "{} of {} queries failed after retries, e.g. {:?}",
        failures.len(),
        answered.load(Ordering::Relaxed) + failures.len() as u64,
        &failures[..failures.len().min(3)]
    );

    // Every job ends succeeded and published once: the versions are exactly 1..=jobs.
    let finished = a
        .rest
        .wait_all_succeeded(&jobs, Duration::from_secs(600))
        .await;
    let attempts: Vec<u64> = finished
        .iter()
        .map(|j| j["attempts"].as_u64().unwrap())
        .collect();
    println!(
        "{} queries answered across two restarts; job attempts {attempts:?}",
        answered.load(Ordering::Relaxed)
    );
    let mut versions: Vec<u64> = finished
        .iter()
        .map(|j| j["artifact"]["version"].as_u64().unwrap())
        .collect();
    versions.sort_unstable();
    assert_eq!(versions, (1..=jobs.len() as u64).collect::<Vec<u64>>());
    let (_, pol) = b.rest.get("/v1/policies/shared").await;
    assert_eq!(
        pol["versions"].as_array().unwrap().len(),
        jobs.len(),
        "{pol}"
    );
    assert_eq!(a.terminate().code(), Some(0));
    assert_eq!(b.terminate().code(), Some(0));
    pg.drop_schema().await;
}
