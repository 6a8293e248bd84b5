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

use clap::Args;
use std::process::ExitCode;
use std::time::Duration;
use tonic::transport::Endpoint;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;

pub const EXIT_NOT_SERVING: u8 = 1;
pub const EXIT_SERVICE_UNKNOWN: u8 = 3;
pub const EXIT_UNREACHABLE: u8 = 4;
pub const EXIT_ERROR: u8 = 5;

#[derive(Args, Debug)]
pub struct HealthArgs {
    /// The service's gRPC address.
    #[arg(long, env = "WYSIWYD_GRPC_URL", default_value = "http://127.0.0.1:50051")]
    pub grpc: String,

    /// Service to check: "" (the server as a whole) or wysiwyd.v1.Densifier; both turn SERVING together.
    #[arg(long, env = "WYSIWYD_HEALTH_SERVICE", default_value = "")]
    pub service: String,

    /// Give up (exit 4) after this many milliseconds, connecting included.
    #[arg(long, env = "WYSIWYD_HEALTH_TIMEOUT_MS", default_value_t = 2000)]
    pub timeout_ms: u64,
}

/// The line to print and the exit code.
#[derive(Debug, PartialEq, Eq)]
pub struct Verdict {
    pub line: String,
    pub code: u8,
}

pub async fn check(args: &HealthArgs) -> Verdict {
    let timeout = Duration::from_millis(args.timeout_ms.max(1));
    let unreachable =
        |why: String| Verdict { line: format!("UNREACHABLE {}: {why}", args.grpc), code: EXIT_UNREACHABLE };
    let endpoint = match Endpoint::from_shared(args.grpc.clone()) {
        Ok(e) => e.connect_timeout(timeout).timeout(timeout),
        Err(e) => return unreachable(format!("bad address: {e}")),
    };
    let call = async {
        let channel = endpoint.connect().await.map_err(|e| unreachable(error_chain(&e)))?;
        let request = HealthCheckRequest { service: args.service.clone() };
        HealthClient::new(channel).check(request).await.map_err(|s| status_verdict(args, &s))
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

fn status_verdict(args: &HealthArgs, s: &tonic::Status) -> Verdict {
    match s.code() {
        tonic::Code::NotFound => {
            Verdict { line: format!("SERVICE_UNKNOWN {:?} at {}", args.service, args.grpc), code: EXIT_SERVICE_UNKNOWN }
        }
        tonic::Code::Unavailable | tonic::Code::DeadlineExceeded | tonic::Code::Cancelled => Verdict {
            line: format!("UNREACHABLE {}: {}: {}", args.grpc, s.code().description(), s.message()),
            code: EXIT_UNREACHABLE,
        },
        code => {
            Verdict { line: format!("ERROR {}: {}: {}", args.grpc, code.description(), s.message()), code: EXIT_ERROR }
        }
    }
}

/// "transport error: tcp connect error: Connection refused" rather than just the outer words.
fn error_chain(e: &dyn std::error::Error) -> String {
    let mut parts = vec![e.to_string()];
    let mut source = e.source();
    while let Some(s) = source {
        parts.push(s.to_string());
        source = s.source();
    }
    parts.join(": ")
}

pub async fn run(args: HealthArgs) -> anyhow::Result<ExitCode> {
    let v = check(&args).await;
    println!("{}", v.line);
    Ok(ExitCode::from(v.code))
}
