//! `causalnav bench map-query`: `GetAction` over real gRPC on a policy planned on map features
//! (docs/design.md §2.2, §7), once with the robot sending every feature and once with it
//! sending only the logged one (the server looks the map features up at the pose). The two
//! modes alternate in blocks within one run, so a noisy host slows both alike.
use super::ScratchDir;
use crate::proto::planner_client::PlannerClient;
use crate::proto::ActionRequest;
use crate::serve::{self, ServeConfig};
use causalnav_core::terrain::{encode_raw, ElevationMap, MapFeature, MapGeometry};
use serde::Serialize;
use std::time::{Duration, Instant};

/// How much to measure.
#[derive(Debug, Clone)]
pub struct MapQueryBenchOptions {
    /// Calls per block; blocks alternate between the two modes.
    pub block: usize,
    /// Blocks per mode.
    pub blocks: usize,
}

/// The measured figures, as JSON.
#[derive(Debug, Clone, Serialize)]
pub struct MapQueryReport {
    /// Calls measured per mode.
    pub calls_per_mode: usize,
    /// Median latency with every feature sent by the client, µs.
    pub client_features_p50_us: f64,
    /// Median latency with the map features looked up by the server, µs.
    pub server_features_p50_us: f64,
    /// `server / client` medians: the target is at most 1.10.
    pub server_over_client: f64,
    /// 99th percentiles, µs, for the same two modes.
    pub client_features_p99_us: f64,
    /// 99th percentile with server-side lookup, µs.
    pub server_features_p99_us: f64,
    /// Both modes chose the same action at every state measured.
    pub same_actions: bool,
}

const SIDE: u32 = 513;
const RES: f64 = 0.25;

/// Rolling hills over [0, 128]² m.
fn hills() -> Result<ElevationMap, String> {
    let g = MapGeometry {
        origin_x: 0.0,
        origin_y: 0.0,
        resolution: RES,
        cols: SIDE,
        rows: SIDE,
    };
    let heights = (0..SIDE)
        .flat_map(|j| {
            (0..SIDE).map(move |i| {
                let (x, y) = (f64::from(i) * RES, f64::from(j) * RES);
                (2.0 * (x / 9.0).sin() * (y / 7.0).cos() + 0.05 * x) as f32
            })
        })
        .collect();
    ElevationMap::new(g, heights).map_err(|e| e.to_string())
}

/// Logged driving on the hills: forward at one of two speeds, the heading wandering.
fn rows(n: usize) -> String {
    let mut out = String::new();
    let (mut x, mut y, mut th) = (40.0f64, 40.0f64, 0.3f64);
    for i in 0..n {
        if i % 50 == 0 {
            let k = i as f64;
            (x, y, th) = (
                30.0 + (k * 0.7).sin() * 20.0,
                60.0 + (k * 0.3).cos() * 20.0,
                (k * 1.3).sin() * 3.0,
            );
        }
        let a = i % 2;
        let v = [0.5, 1.5][a];
        // Kept on the map (the episodes are short; this only trims their rare far ends).
        let (nx, ny) = (
            (x + 0.5 * v * th.cos()).clamp(5.0, 123.0),
            (y + 0.5 * v * th.sin()).clamp(5.0, 123.0),
        );
        let nth = (th + 0.05 * ((i as f64) * 0.9).sin()).clamp(-3.1, 3.1);
        out.push_str(&format!(
            "{{\"episode\":\"e{}\",\"t\":{},\"state\":[{x},{y},{th}],\"feature\":[0.6],\"action\":{a},\"next_state\":[{nx},{ny},{nth}]}}\n",
            i / 50,
            i % 50
        ));
        (x, y, th) = (nx, ny, nth);
    }
    out
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let k = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted.get(k).copied().unwrap_or(f64::NAN)
}

/// Start a server, upload the map and the logs, plan on the map, then time `GetAction`.
pub async fn run(opts: &MapQueryBenchOptions) -> Result<MapQueryReport, String> {
    if opts.block == 0 || opts.blocks == 0 {
        return Err("blocks and calls per block must be ≥ 1".into());
    }
    let e = |e: &dyn std::fmt::Display| e.to_string();
    let dir = ScratchDir::new()?;
    let mut config = ServeConfig::ephemeral(format!("sqlite:{}", dir.0.join("bench.db").display()));
    config.insecure_no_auth = true;
    config.workers = 1;
    let server = serve::start(config).await.map_err(|x| e(&x))?;
    let service = server.service().clone();
    let map = hills()?;
    let body = bytes::Bytes::from(encode_raw(&map));
    service
        .put_map(
            "hills",
            Some(crate::service::RAW_MAP_CONTENT_TYPE),
            None,
            futures::stream::once(async { Ok::<_, std::convert::Infallible>(body) }),
        )
        .await
        .map_err(|x| e(&x))?;
    let schema: causalnav_core::estimate::Schema = serde_json::from_value(serde_json::json!({
        "state": [{"name": "x", "kind": "linear"}, {"name": "y", "kind": "linear"},
                  {"name": "heading", "kind": "angle"}],
        "features": [{"name": "friction"}, {"name": "pitch", "map": {"kind": "grade_along"}},
                     {"name": "rough", "map": {"kind": "roughness"}}],
        "action_params": ["v"],
        "actions": [{"name": "slow", "params": [0.5]}, {"name": "fast", "params": [1.5]}],
        "pose": {"x": "x", "y": "y", "heading": "heading"},
        "map": "hills"
    }))
    .map_err(|x| e(&x))?;
    let ds = service
        .create_dataset("bench", &schema)
        .await
        .map_err(|x| e(&x))?;
    let logs = bytes::Bytes::from(rows(5000));
    service
        .upload(
            ds.id,
            Some("application/x-ndjson"),
            None,
            futures::stream::once(async { Ok::<_, std::convert::Infallible>(logs) }),
            None,
        )
        .await
        .map_err(|x| e(&x))?;
    let spec: crate::jobs::JobSpec = serde_json::from_value(serde_json::json!({
        "kind": "plan", "dataset": ds.id, "publish_as": "hills",
        "estimator": {"estimator": "regression", "k": 32},
        "planner": {"support": {"layout": "grid", "shape": [12, 12, 8]}, "gamma": 0.9,
                    "max_iterations": 20,
                    "reward": {"kind": "expression", "expr": "-((x - 64)^2 + (y - 64)^2) / 100"}},
        "feature": {"kind": "map", "value": [0.6]}
    }))
    .map_err(|x| e(&x))?;
    let job = service.submit_job(&spec).await.map_err(|x| e(&x))?;
    let deadline = Instant::now() + Duration::from_secs(600);
    loop {
        let j = service.job(job.id).await.map_err(|x| e(&x))?;
        if j.status.is_terminal() {
            if j.status != crate::store::JobStatus::Succeeded {
                return Err(format!("the plan job ended {:?}: {:?}", j.status, j.error));
            }
            break;
        }
        if Instant::now() > deadline {
            return Err("the plan job did not finish in 10 minutes".into());
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }

    let mut client = PlannerClient::connect(server.grpc_url())
        .await
        .map_err(|x| e(&x))?;
    // States on the data's part of the map; the client-sent features are the map's own.
    let states: Vec<[f64; 3]> = (0..opts.block)
        .map(|i| {
            let k = i as f64;
            [
                25.0 + 20.0 * (k * 0.61).sin(),
                55.0 + 20.0 * (k * 0.37).cos(),
                (k * 0.83).sin() * 3.0,
            ]
        })
        .collect();
    let kinds = [
        MapFeature::GradeAlong,
        MapFeature::Roughness { half_window: 2 },
    ];
    let full: Vec<Vec<f64>> = states
        .iter()
        .map(|s| {
            let mut d = [0.0; 2];
            map.features_at(&kinds, s[0], s[1], s[2], &mut d)
                .map(|()| vec![0.6, d[0], d[1]])
                .map_err(|x| e(&x))
        })
        .collect::<Result<_, _>>()?;
    let mut lat = [Vec::new(), Vec::new()];
    let mut actions = [Vec::new(), Vec::new()];
    // One untimed block of each first: connection set-up and the policy's first load.
    for round in 0..=opts.blocks {
        for mode in 0..2 {
            for (s, f) in states.iter().zip(&full) {
                let feature = if mode == 0 { f.clone() } else { vec![0.6] };
                let t = Instant::now();
                let reply = client
                    .get_action(ActionRequest {
                        policy: "hills".into(),
                        state: s.to_vec(),
                        feature,
                        request_id: String::new(),
                    })
                    .await
                    .map_err(|x| e(&x))?
                    .into_inner();
                if round > 0 {
                    lat[mode].push(t.elapsed().as_secs_f64() * 1e6);
                    actions[mode].push(reply.action);
                }
            }
        }
    }
    drop(client);
    server.shutdown().await.map_err(|x| e(&x))?;
    for l in &mut lat {
        l.sort_by(f64::total_cmp);
    }
    let (c50, s50) = (percentile(&lat[0], 0.5), percentile(&lat[1], 0.5));
    Ok(MapQueryReport {
        calls_per_mode: lat[0].len(),
        client_features_p50_us: c50,
        server_features_p50_us: s50,
        server_over_client: s50 / c50,
        client_features_p99_us: percentile(&lat[0], 0.99),
        server_features_p99_us: percentile(&lat[1], 0.99),
        same_actions: actions[0] == actions[1],
    })
}
