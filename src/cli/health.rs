//! `wysiwyd health`: a gRPC health check (`grpc.health.v1.Health/Check`)
//! for orchestrators and the container's HEALTHCHECK. One try, bounded by
//! `--timeout-ms`; prints one line and exits with a code that says what
//! happened, so a probe can tell "up but not ready" from "down":
//!
//! | exit | line | meaning |
//! |---|---|---|
//! | 0 | `SERVING` | ready: models loaded and warmed, not draining |
//! | 1 | `NOT_SERVING` (or `UNKNOWN`) | up, not ready: loading, draining, or a model without a worker |
//! | 3 | `SERVICE_UNKNOWN ...` | up, but it does not know `--service` |
//! | 4 | `UNREACHABLE ...` | no answer: refused, bad address, or no reply within the timeout |
//! | 5 | `ERROR ...` | answered with another gRPC error |
//!
//! (2 is left alone: Docker reserves it, and clap exits 2 on a usage error.)
//!
//! A TLS + token server: `--tls-ca` (the default address then turns
//! https://) and `--token-file`, unless it exempts health checks; a refused
//! token is exit 5 (`ERROR <url>: ...: this server needs a bearer token ...`).

use crate::client::{error_chain, CredentialArgs};
use clap::Args;
use std::process::ExitCode;
use std::time::Duration;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;

pub const EXIT_NOT_SERVING: u8 = 1;
pub const EXIT_SERVICE_UNKNOWN: u8 = 3;
pub const EXIT_UNREACHABLE: u8 = 4;
pub const EXIT_ERROR: u8 = 5;

#[derive(Args, Debug)]
pub struct HealthArgs {
    /// The service's gRPC address (default: the address `serve` listens on
    /// by WYSIWYD_GRPC_ADDR, a wildcard host read as 127.0.0.1, so a
    /// container's HEALTHCHECK follows its configured port; else
    /// http://127.0.0.1:50051).
    #[arg(long, env = "WYSIWYD_GRPC_URL")]
    pub grpc: Option<String>,

    /// Service to check: "" (the server as a whole) or wysiwyd.v1.Densifier; both turn SERVING together.
    #[arg(long, env = "WYSIWYD_HEALTH_SERVICE", default_value = "")]
    pub service: String,

    /// Give up (exit 4) after this many milliseconds, connecting included.
    #[arg(long, env = "WYSIWYD_HEALTH_TIMEOUT_MS", default_value_t = 2000)]
    pub timeout_ms: u64,

    #[command(flatten)]
    pub credentials: CredentialArgs,
}

/// The line to print and the exit code.
#[derive(Debug, PartialEq, Eq)]
pub struct Verdict {
    pub line: String,
    pub code: u8,
}

/// The URL to check: `--grpc`, else the server's own listen address.
fn target(args: &HealthArgs) -> String {
    target_of(args.grpc.as_deref(), std::env::var("WYSIWYD_GRPC_ADDR").ok())
}

fn target_of(grpc: Option<&str>, listen: Option<String>) -> String {
    if let Some(url) = grpc {
        return url.to_string();
    }
    let listen = listen.unwrap_or_else(|| "127.0.0.1:50051".into());
    let local = listen.replacen("0.0.0.0:", "127.0.0.1:", 1).replacen("[::]:", "[::1]:", 1);
    format!("http://{local}")
}

pub async fn check(args: &HealthArgs) -> Verdict {
    let timeout = Duration::from_millis(args.timeout_ms.max(1));
    let credentials = match args.credentials.load() {
        Ok(c) => c,
        Err(e) => return Verdict { line: format!("ERROR {e:#}"), code: EXIT_ERROR },
    };
    let url = credentials.url(&target(args));
    let unreachable = |why: String| Verdict { line: format!("UNREACHABLE {url}: {why}"), code: EXIT_UNREACHABLE };
    let endpoint = match credentials.endpoint(&url) {
        Ok(e) => e.connect_timeout(timeout).timeout(timeout),
        Err(e) => return unreachable(format!("{e:#}")),
    };
    let call = async {
        let channel = endpoint.connect().await.map_err(|e| unreachable(error_chain(&e)))?;
        let request = HealthCheckRequest { service: args.service.clone() };
        let mut client = HealthClient::with_interceptor(channel, credentials.interceptor());
        client.check(request).await.map_err(|s| status_verdict(args, &url, &s))
    };
    match tokio::time::timeout(timeout, call).await {
        Err(_) => unreachable(format!("no answer within {} ms", timeout.as_millis())),
        Ok(Err(v)) => v,
        Ok(Ok(resp)) => {
            let status = ServingStatus::try_from(resp.into_inner().status).unwrap_or(ServingStatus::Unknown);
            let code = if status == ServingStatus::Serving { 0 } else { EXIT_NOT_SERVING };
            Verdict { line: status.as_str_name().to_string(), code }
        }
    }
}

fn status_verdict(args: &HealthArgs, url: &str, s: &tonic::Status) -> Verdict {
    match s.code() {
        tonic::Code::NotFound => {
            Verdict { line: format!("SERVICE_UNKNOWN {:?} at {}", args.service, url), code: EXIT_SERVICE_UNKNOWN }
        }
        tonic::Code::Unavailable | tonic::Code::DeadlineExceeded | tonic::Code::Cancelled => Verdict {
            line: format!("UNREACHABLE {}: {}: {}", url, s.code().description(), s.message()),
            code: EXIT_UNREACHABLE,
        },
        code => Verdict { line: format!("ERROR {}: {}: {}", url, code.description(), s.message()), code: EXIT_ERROR },
    }
}

pub async fn run(args: HealthArgs) -> anyhow::Result<ExitCode> {
    let v = check(&args).await;
    println!("{}", v.line);
    Ok(ExitCode::from(v.code))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_target_follows_the_servers_listen_address() {
        assert_eq!(target_of(Some("http://h:1"), Some("0.0.0.0:7".into())), "http://h:1");
        assert_eq!(target_of(None, Some("0.0.0.0:50151".into())), "http://127.0.0.1:50151");
        assert_eq!(target_of(None, Some("[::]:9".into())), "http://[::1]:9");
        assert_eq!(target_of(None, Some("10.1.2.3:5".into())), "http://10.1.2.3:5");
        assert_eq!(target_of(None, None), "http://127.0.0.1:50051");
    }
}
