//! TLS on both listeners (docs/design.md §5.3): one certificate chain and key for REST and
//! gRPC, read from PEM files at start, and optionally a client CA from which gRPC then requires
//! a certificate of every caller (mutual TLS for robots).
use std::path::{Path, PathBuf};
use std::sync::Arc;

use axum::Router;
use hyper_util::rt::{TokioExecutor, TokioIo};
use hyper_util::server::conn::auto;
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use rustls_pki_types::pem::PemObject;
use rustls_pki_types::{CertificateDer, PrivateKeyDer};
use thiserror::Error;
use tokio::net::TcpListener;
use tokio_rustls::rustls;
use tokio_rustls::TlsAcceptor;
use tokio_util::sync::CancellationToken;

/// Where the server's TLS material lives.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TlsFiles {
    /// PEM certificate chain, leaf first.
    pub cert: PathBuf,
    /// PEM private key of the leaf.
    pub key: PathBuf,
    /// PEM CA certificates that gRPC client certificates must chain to (mutual TLS).
    pub client_ca: Option<PathBuf>,
}

/// The TLS material could not be used.
#[derive(Debug, Error)]
pub enum TlsError {
    /// A file could not be read.
    #[error("reading {path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A file holds no usable PEM item of the kind needed.
    #[error("{path}: {what}")]
    Pem {
        /// The file.
        path: PathBuf,
        /// What is missing or malformed.
        what: String,
    },
    /// rustls refused the certificate and key.
    #[error("the certificate and key do not make a TLS configuration: {0}")]
    Config(#[from] rustls::Error),
}

/// ring, the one provider compiled in. It keeps the build free of aws-lc's C and assembly
/// build; its key exchanges (X25519, P-256, P-384) are the classical ones that robot clients
/// negotiate today. rustls 0.23.48 deprecated it for lacking post-quantum key exchange, and
/// moving to aws-lc-rs is this function and one Cargo feature.
#[allow(deprecated)]
fn crypto_provider() -> rustls::crypto::CryptoProvider {
    rustls::crypto::ring::default_provider()
}

/// The process-wide rustls provider, installed on first use: tonic builds its server and
/// client configurations from the process default, our REST acceptor from the returned one.
pub fn process_provider() -> Arc<rustls::crypto::CryptoProvider> {
    // Fails only when a provider is already installed, which is then the one returned.
    let _ = rustls::crypto::CryptoProvider::install_default(crypto_provider());
    rustls::crypto::CryptoProvider::get_default()
        .cloned()
        .unwrap_or_else(|| Arc::new(crypto_provider()))
}

/// Every CERTIFICATE block of a PEM file, at least one.
fn certificates(path: &Path, pem: &[u8]) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let pem_error = |what: String| TlsError::Pem {
        path: path.to_owned(),
        what,
    };
    let certs = CertificateDer::pem_slice_iter(pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| pem_error(format!("malformed certificate: {e}")))?;
    if certs.is_empty() {
        return Err(pem_error("no CERTIFICATE block".into()));
    }
    Ok(certs)
}

fn read(path: &Path) -> Result<Vec<u8>, TlsError> {
    std::fs::read(path).map_err(|source| TlsError::Read {
        path: path.to_owned(),
        source,
    })
}

/// Both listeners' TLS, loaded once at start.
pub struct ServerTls {
    /// The REST listener's acceptor (HTTP/1.1 and HTTP/2 by ALPN).
    pub rest: TlsAcceptor,
    /// The gRPC listener's configuration.
    pub grpc: tonic::transport::ServerTlsConfig,
}

impl ServerTls {
    /// Read and check the files; a broken file stops the server at start, never at the first
    /// handshake.
    pub fn load(files: &TlsFiles) -> Result<Self, TlsError> {
        let provider = process_provider();
        let cert_pem = read(&files.cert)?;
        let key_pem = read(&files.key)?;
        let pem_error = |path: &Path, what: String| TlsError::Pem {
            path: path.to_owned(),
            what,
        };
        let chain = certificates(&files.cert, &cert_pem)?;
        let key = PrivateKeyDer::from_pem_slice(&key_pem)
            .map_err(|e| pem_error(&files.key, format!("no usable PRIVATE KEY block: {e}")))?;
        let mut rest = rustls::ServerConfig::builder_with_provider(provider)
            .with_safe_default_protocol_versions()?
            .with_no_client_auth()
            .with_single_cert(chain, key)?;
        rest.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
        let mut grpc = tonic::transport::ServerTlsConfig::new()
            .identity(tonic::transport::Identity::from_pem(&cert_pem, &key_pem));
        if let Some(ca) = &files.client_ca {
            let ca_pem = read(ca)?;
            certificates(ca, &ca_pem)?;
            grpc = grpc.client_ca_root(tonic::transport::Certificate::from_pem(ca_pem));
        }
        Ok(Self {
            rest: TlsAcceptor::from(Arc::new(rest)),
            grpc,
        })
    }
}

/// Serve `app` over TLS on `listener` until `stop`, then let open connections finish their
/// requests (the caller bounds how long it waits). A failed handshake ends that connection only.
pub async fn serve_rest(
    listener: TcpListener,
    acceptor: TlsAcceptor,
    app: Router,
    stop: CancellationToken,
) -> std::io::Result<()> {
    let graceful = GracefulShutdown::new();
    let http = auto::Builder::new(TokioExecutor::new());
    loop {
        let (tcp, peer) = tokio::select! {
            _ = stop.cancelled() => break,
            accepted = listener.accept() => match accepted {
                Ok(pair) => pair,
                Err(e) => {
                    // Out of descriptors and the like: the next accept may succeed.
                    tracing::warn!(error = %e, "accepting a REST connection failed");
                    continue;
                }
            },
        };
        let (acceptor, app, http) = (acceptor.clone(), app.clone(), http.clone());
        let watcher = graceful.watcher();
        tokio::spawn(async move {
            let tls = match acceptor.accept(tcp).await {
                Ok(tls) => tls,
                Err(e) => {
                    tracing::debug!(%peer, error = %e, "TLS handshake failed");
                    return;
                }
            };
            let service = TowerToHyperService::new(app);
            let conn = http.serve_connection_with_upgrades(TokioIo::new(tls), service);
            if let Err(e) = watcher.watch(conn.into_owned()).await {
                tracing::debug!(%peer, error = %e, "REST connection ended with an error");
            }
        });
    }
    graceful.shutdown().await;
    Ok(())
}
