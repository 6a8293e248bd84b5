//! TLS for both servers (rustls on the `ring` provider): the certificate
//! files, checked once at start, and the HTTP side's TLS listener.
//!
//! gRPC uses tonic's own TLS (`ServerTlsConfig`, handshakes run beside the
//! accept loop); the HTTP server (`transport::serve_http`) has no TLS of its
//! own, so [`TlsListener`] is an `axum::serve::Listener` whose connections
//! come out of the handshake already: the server and its graceful shutdown
//! stay as they are, so the drain (see the `server` module docs) is the
//! same with TLS and without.
//!
//! Client certificates (mTLS): with a client CA every connection must show a
//! certificate signed by it; the handshake fails otherwise, before any
//! request is read.

use anyhow::Context as _;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tokio_rustls::rustls;
use tokio_rustls::rustls::pki_types::pem::PemObject as _;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::TlsAcceptor;
use tokio_util::sync::CancellationToken;

/// A TLS handshake that takes longer is dropped (a client that connects and
/// says nothing must not hold a task and a socket for ever).
pub const HANDSHAKE_TIMEOUT: Duration = Duration::from_secs(10);

/// Handshaken HTTP connections waiting for the HTTP server to take them.
const ACCEPTED_QUEUE: usize = 64;

/// Where the server's certificate, key and (for mTLS) client CA are.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TlsPaths {
    /// PEM: the server's certificate chain, leaf first.
    pub cert: PathBuf,
    /// PEM: the certificate's private key (PKCS#8, PKCS#1 or SEC1).
    pub key: PathBuf,
    /// PEM: the CA(s) client certificates must be signed by; None = no client certificates asked for.
    pub client_ca: Option<PathBuf>,
}

/// The loaded and checked TLS material: tonic's configuration for gRPC and
/// the rustls acceptor for HTTP, both from the same files.
#[derive(Clone)]
pub struct Tls {
    grpc: tonic::transport::ServerTlsConfig,
    http: TlsAcceptor,
    mutual: bool,
}

impl std::fmt::Debug for Tls {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Tls").field("mutual", &self.mutual).finish_non_exhaustive()
    }
}

fn read(path: &Path, what: &str) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read the {what} {}", path.display()))
}

fn certificates(pem: &[u8], path: &Path, what: &str) -> anyhow::Result<Vec<CertificateDer<'static>>> {
    let certs = CertificateDer::pem_slice_iter(pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| anyhow::anyhow!("the {what} {} is not valid PEM: {e}", path.display()))?;
    anyhow::ensure!(!certs.is_empty(), "the {what} {} holds no PEM certificate", path.display());
    Ok(certs)
}

/// The ring provider, also installed as the process default so that every
/// rustls user in the process (tonic's acceptor included) agrees on it.
/// rustls deprecates it (no post-quantum key exchange); the alternative,
/// aws-lc-rs, needs cmake and nasm to build, which this project avoids.
#[allow(deprecated)]
fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    let ring = Arc::new(rustls::crypto::ring::default_provider());
    // Err = a default is already installed (by an earlier server in this process): keep it.
    let _ = rustls::crypto::CryptoProvider::install_default(rustls::crypto::ring::default_provider());
    ring
}

impl Tls {
    /// Reads and checks the files: every certificate parses, the key parses
    /// and belongs to the certificate, the client CA is a usable trust root.
    /// The error names the file and what is wrong with it.
    pub fn load(paths: &TlsPaths) -> anyhow::Result<Tls> {
        let cert_pem = read(&paths.cert, "TLS certificate")?;
        let key_pem = read(&paths.key, "TLS key")?;
        let chain = certificates(&cert_pem, &paths.cert, "TLS certificate")?;
        let key = PrivateKeyDer::from_pem_slice(&key_pem)
            .map_err(|e| anyhow::anyhow!("the TLS key {} holds no usable private key: {e}", paths.key.display()))?;
        let provider = provider();
        let builder = rustls::ServerConfig::builder_with_provider(provider.clone())
            .with_safe_default_protocol_versions()
            .context("rustls protocol versions")?;
        let mut grpc = tonic::transport::ServerTlsConfig::new()
            .identity(tonic::transport::Identity::from_pem(&cert_pem, &key_pem));
        let builder = match &paths.client_ca {
            Some(ca_path) => {
                let ca_pem = read(ca_path, "TLS client CA")?;
                let mut roots = rustls::RootCertStore::empty();
                for ca in certificates(&ca_pem, ca_path, "TLS client CA")? {
                    roots.add(ca).with_context(|| format!("the TLS client CA {} is unusable", ca_path.display()))?;
                }
                let verifier = rustls::server::WebPkiClientVerifier::builder_with_provider(Arc::new(roots), provider)
                    .build()
                    .with_context(|| format!("the TLS client CA {} is unusable", ca_path.display()))?;
                grpc = grpc.client_ca_root(tonic::transport::Certificate::from_pem(&ca_pem));
                builder.with_client_cert_verifier(verifier)
            }
            None => builder.with_no_client_auth(),
        };
        let mut http = builder.with_single_cert(chain, key).with_context(|| {
            format!("the TLS key {} does not fit the certificate {}", paths.key.display(), paths.cert.display())
        })?;
        http.alpn_protocols = vec![b"h2".to_vec(), b"http/1.1".to_vec()];
        Ok(Tls {
            grpc: grpc.timeout(HANDSHAKE_TIMEOUT),
            http: TlsAcceptor::from(Arc::new(http)),
            mutual: paths.client_ca.is_some(),
        })
    }

    /// Whether clients must show a certificate (mTLS).
    pub fn is_mutual(&self) -> bool {
        self.mutual
    }

    /// tonic's side of the same settings.
    pub fn grpc_config(&self) -> tonic::transport::ServerTlsConfig {
        self.grpc.clone()
    }

    /// Wraps `listener`: its connections come out handshaken, until `stop`.
    pub fn listen(&self, listener: TcpListener, stop: &CancellationToken) -> std::io::Result<TlsListener> {
        let local = listener.local_addr()?;
        let (tx, rx) = mpsc::channel(ACCEPTED_QUEUE);
        let task = tokio::spawn(accept_loop(listener, self.http.clone(), tx, stop.clone()));
        Ok(TlsListener { rx, local, task })
    }
}

type Accepted = (tokio_rustls::server::TlsStream<TcpStream>, SocketAddr);

/// Accepts TCP connections and handshakes each in a task of its own, so a
/// slow or silent client delays only itself.
async fn accept_loop(
    listener: TcpListener,
    acceptor: TlsAcceptor,
    tx: mpsc::Sender<Accepted>,
    stop: CancellationToken,
) {
    loop {
        let (tcp, peer) = tokio::select! {
            _ = stop.cancelled() => return,
            r = listener.accept() => match r {
                Ok(conn) => conn,
                Err(e) => {
                    accept_error(e).await;
                    continue;
                }
            },
        };
        let (acceptor, tx) = (acceptor.clone(), tx.clone());
        tokio::spawn(async move {
            match tokio::time::timeout(HANDSHAKE_TIMEOUT, acceptor.accept(tcp)).await {
                Ok(Ok(tls)) => {
                    // Err = the server stopped meanwhile: the connection is dropped.
                    let _ = tx.send((tls, peer)).await;
                }
                Ok(Err(e)) => tracing::debug!(%peer, error = %e, "TLS handshake failed"),
                Err(_) => tracing::debug!(%peer, "TLS handshake timed out"),
            }
        });
    }
}

/// As `axum::serve` does: a connection's own error is skipped at once; any
/// other (out of file descriptors) waits a moment rather than spin.
async fn accept_error(e: std::io::Error) {
    use std::io::ErrorKind::{ConnectionAborted, ConnectionRefused, ConnectionReset};
    if !matches!(e.kind(), ConnectionRefused | ConnectionAborted | ConnectionReset) {
        tracing::error!(error = %e, "accept failed");
        tokio::time::sleep(Duration::from_secs(1)).await;
    }
}

/// The HTTP server's TLS listener (see the module docs). Dropping it (as
/// the HTTP server does once shutdown starts) stops accepting.
pub struct TlsListener {
    rx: mpsc::Receiver<Accepted>,
    local: SocketAddr,
    task: JoinHandle<()>,
}

impl Drop for TlsListener {
    fn drop(&mut self) {
        self.task.abort();
    }
}

impl axum::serve::Listener for TlsListener {
    type Io = tokio_rustls::server::TlsStream<TcpStream>;
    type Addr = SocketAddr;

    async fn accept(&mut self) -> (Self::Io, Self::Addr) {
        match self.rx.recv().await {
            Some(conn) => conn,
            // The accept loop ended (stopped): nothing more will come.
            None => std::future::pending().await,
        }
    }

    fn local_addr(&self) -> std::io::Result<SocketAddr> {
        Ok(self.local)
    }
}
