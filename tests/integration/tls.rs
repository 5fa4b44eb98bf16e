//! TLS on both listeners and mutual TLS on gRPC (docs/design.md §5.3), with a CA and
//! certificates made at run time: a TLS client gets through, a plaintext client does not, and
//! under mutual TLS a client certificate from another CA (or none) is refused.
use crate::common;

use std::path::{Path, PathBuf};

use causalnav::serve::{self, RunningServer};
use common::*;
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose,
};
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;

/// A certificate authority made for one test.
fn authority(name: &str) -> CertifiedIssuer<'static, KeyPair> {
    let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.distinguished_name.push(DnType::CommonName, name);
    params.key_usages = vec![
        KeyUsagePurpose::KeyCertSign,
        KeyUsagePurpose::DigitalSignature,
    ];
    CertifiedIssuer::self_signed(params, KeyPair::generate().unwrap()).unwrap()
}

/// A leaf issued by `ca`, written as `<name>.crt` and `<name>.key` in `dir`.
fn leaf(dir: &Path, name: &str, ca: &CertifiedIssuer<'_, KeyPair>, client: bool) -> [PathBuf; 2] {
    let mut params = CertificateParams::new(vec!["localhost".into(), "127.0.0.1".into()]).unwrap();
    params.distinguished_name.push(DnType::CommonName, name);
    params.extended_key_usages = vec![if client {
        ExtendedKeyUsagePurpose::ClientAuth
    } else {
        ExtendedKeyUsagePurpose::ServerAuth
    }];
    let key = KeyPair::generate().unwrap();
    let cert = params.signed_by(&key, ca).unwrap();
    let paths = [
        dir.join(format!("{name}.crt")),
        dir.join(format!("{name}.key")),
    ];
    std::fs::write(&paths[0], cert.pem()).unwrap();
    std::fs::write(&paths[1], key.serialize_pem()).unwrap();
    paths
}

struct Pki {
    dir: tempfile::TempDir,
    ca: PathBuf,
    server: [PathBuf; 2],
    robot: [PathBuf; 2],
    stranger: [PathBuf; 2],
}

fn pki() -> Pki {
    let dir = tempfile::tempdir().unwrap();
    let ca = authority("causalnav test CA");
    let other = authority("some other CA");
    let ca_path = dir.path().join("ca.crt");
    std::fs::write(&ca_path, ca.pem()).unwrap();
    Pki {
        server: leaf(dir.path(), "server", &ca, false),
        robot: leaf(dir.path(), "robot", &ca, true),
        stranger: leaf(dir.path(), "stranger", &other, true),
        ca: ca_path,
        dir,
    }
}

async fn start_tls(pki: &Pki, mutual: bool) -> RunningServer {
    serve::init_logging(serve::LogFormat::Text, "warn");
    let mut config = config_in(pki.dir.path());
    config.tls_cert = Some(pki.server[0].clone());
    config.tls_key = Some(pki.server[1].clone());
    config.tls_client_ca = mutual.then(|| pki.ca.clone());
    serve::start(config).await.expect("TLS server starts")
}

/// The Planner's health over a channel to `url`, with `tls` if given.
async fn health(url: &str, tls: Option<ClientTlsConfig>) -> Result<ServingStatus, String> {
    let mut endpoint = Channel::from_shared(url.to_owned()).unwrap();
    if let Some(tls) = tls {
        endpoint = endpoint.tls_config(tls).map_err(|e| e.to_string())?;
    }
    let channel = endpoint.connect().await.map_err(|e| format!("{e:?}"))?;
    let reply = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: "causalnav.v1.Planner".into(),
        })
        .await
        .map_err(|s| s.to_string())?;
    Ok(reply.into_inner().status())
}

fn trusting(pki: &Pki) -> ClientTlsConfig {
    let ca = std::fs::read(&pki.ca).unwrap();
    ClientTlsConfig::new()
        .ca_certificate(Certificate::from_pem(ca))
        .domain_name("localhost")
}

fn identity(pair: &[PathBuf; 2]) -> Identity {
    Identity::from_pem(
        std::fs::read(&pair[0]).unwrap(),
        std::fs::read(&pair[1]).unwrap(),
    )
}

#[tokio::test]
async fn both_listeners_speak_tls_and_refuse_plaintext() {
    let pki = pki();
    let server = start_tls(&pki, false).await;
    assert!(server.rest_url().starts_with("https://"));
    let ca = reqwest::Certificate::from_pem(&std::fs::read(&pki.ca).unwrap()).unwrap();
    let https = reqwest::Client::builder()
        .add_root_certificate(ca)
        .build()
        .unwrap();
    let reply = https
        .get(format!("{}/healthz", server.rest_url()))
        .send()
        .await
        .expect("REST over TLS");
    assert_eq!(reply.status(), 200);
    let plain = reqwest::get(format!("http://{}/healthz", server.rest_addr)).await;
    assert!(plain.is_err(), "plaintext REST got {plain:?}");

    let grpc = server.grpc_url();
    assert_eq!(
        health(&grpc, Some(trusting(&pki))).await,
        Ok(ServingStatus::Serving)
    );
    let plain = health(&format!("http://{}", server.grpc_addr), None).await;
    assert!(plain.is_err(), "plaintext gRPC got {plain:?}");
    // A client that does not trust the server's CA refuses it.
    let untrusting = ClientTlsConfig::new().domain_name("localhost");
    assert!(health(&grpc, Some(untrusting)).await.is_err());
    server.shutdown().await.unwrap();
}

#[tokio::test]
async fn mutual_tls_admits_only_clients_of_the_configured_ca() {
    let pki = pki();
    let server = start_tls(&pki, true).await;
    let grpc = server.grpc_url();
    assert_eq!(
        health(&grpc, Some(trusting(&pki).identity(identity(&pki.robot)))).await,
        Ok(ServingStatus::Serving)
    );
    let none = health(&grpc, Some(trusting(&pki))).await;
    assert!(none.is_err(), "no client certificate got {none:?}");
    let stranger = health(
        &grpc,
        Some(trusting(&pki).identity(identity(&pki.stranger))),
    )
    .await;
    assert!(
        stranger.is_err(),
        "another CA's certificate got {stranger:?}"
    );
    server.shutdown().await.unwrap();
}

/// `causalnav loadtest` (and `query`, which shares its connection flags) over mutual TLS.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_cli_client_speaks_mutual_tls() {
    let pki = pki();
    let server = start_tls(&pki, true).await;
    let path = |p: &PathBuf| p.display().to_string();
    let run = |with_identity: bool| {
        let mut args = vec![
            "loadtest".to_string(),
            "--grpc-url".into(),
            format!("https://localhost:{}", server.grpc_addr.port()),
            "--tls-ca".into(),
            path(&pki.ca),
            "--policy".into(),
            "unused".into(),
            "--rpc".into(),
            "health-check".into(),
            "--duration-secs".into(),
            "0.3".into(),
            "--concurrency".into(),
            "2".into(),
            "--connections".into(),
            "1".into(),
            "--state".into(),
            "0,0".into(),
        ];
        if with_identity {
            args.extend([
                "--tls-cert".into(),
                path(&pki.robot[0]),
                "--tls-key".into(),
                path(&pki.robot[1]),
            ]);
        }
        std::process::Command::new(env!("CARGO_BIN_EXE_causalnav"))
            .args(args)
            .output()
            .expect("run causalnav loadtest")
    };
    // Blocking on the child is fine: the server runs on the runtime's other worker.
    let (ok, refused) = (run(true), run(false));
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&ok.stdout).unwrap();
    assert!(report["requests"].as_u64().unwrap() > 0, "{report}");
    assert_eq!(report["errors"], 0, "{report}");
    assert!(
        !refused.status.success(),
        "no client certificate, yet it succeeded"
    );
    server.shutdown().await.unwrap();
}

/// Unusable TLS settings stop the server at start with a message naming what is wrong, never at
/// the first handshake.
#[tokio::test]
async fn unusable_tls_files_stop_the_server_at_start() {
    let pki = pki();
    let cases = [
        (
            Some(pki.dir.path().join("missing.crt")),
            Some(pki.server[1].clone()),
            "missing.crt",
        ),
        (
            Some(pki.server[1].clone()),
            Some(pki.server[1].clone()),
            "no CERTIFICATE block",
        ),
        (
            Some(pki.server[0].clone()),
            Some(pki.server[0].clone()),
            "PRIVATE KEY",
        ),
        (Some(pki.server[0].clone()), None, "go together"),
    ];
    for (cert, key, want) in cases {
        let mut config = config_in(pki.dir.path());
        config.tls_cert = cert;
        config.tls_key = key;
        match serve::start(config).await {
            Ok(server) => {
                server.shutdown().await.unwrap();
                panic!("started despite {want}");
            }
            Err(e) => assert!(e.to_string().contains(want), "{e} (wanted {want})"),
        }
    }
}
