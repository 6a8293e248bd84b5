//! `--spawn-server`: the service started inside the bench process through
//! the library's own serve path (`Core::start` + `transport::start`), on the
//! targets' addresses, so one command produces the whole report.

use crate::target::{Scheme, Target};
use std::net::SocketAddr;
use std::sync::Arc;
use wysiwyd_core::config::CoreConfig;
use wysiwyd_core::Core;
use wysiwyd_server::Servers;

/// The running in-process service.
pub struct Spawned {
    core: Arc<Core>,
    servers: Option<Servers>,
}

impl Spawned {
    pub fn core(&self) -> &Core {
        &self.core
    }

    /// Drains and stops both servers (idempotent).
    pub async fn stop(&mut self) -> anyhow::Result<()> {
        match self.servers.take() {
            Some(s) => s.shutdown().await,
            None => Ok(()),
        }
    }
}

/// The one bind address of a scheme among the targets (127.0.0.1:0 when none).
fn bind_addr(targets: &[Target], scheme: Scheme) -> anyhow::Result<SocketAddr> {
    let mut addrs: Vec<&str> = targets.iter().filter(|t| t.scheme == scheme).map(|t| t.authority.as_str()).collect();
    addrs.dedup();
    match addrs.as_slice() {
        [] => Ok(SocketAddr::from(([127, 0, 0, 1], 0))),
        [one] => one.parse().map_err(|_| {
            anyhow::anyhow!("--spawn-server binds the target's address; {one:?} is not an ip:port (e.g. 127.0.0.1:0)")
        }),
        more => anyhow::bail!("--spawn-server starts one service; the targets name several addresses {more:?}"),
    }
}

/// Starts the service and returns it with the targets pointed at the
/// addresses it actually bound (port 0 becomes the chosen port).
pub async fn start(config: CoreConfig, targets: &[Target]) -> anyhow::Result<(Spawned, Vec<Target>)> {
    let grpc = bind_addr(targets, Scheme::Grpc)?;
    let http = bind_addr(targets, Scheme::Http)?;
    println!("starting the service in-process (models in {})", config.models_dir.display());
    let core = Arc::new(Core::start(config).await.map_err(|e| anyhow::anyhow!("{e}"))?);
    let servers = wysiwyd_server::start(core.clone(), grpc, http).await?;
    let rewritten = targets
        .iter()
        .map(|t| Target {
            scheme: t.scheme,
            authority: match t.scheme {
                Scheme::Grpc => servers.grpc.to_string(),
                Scheme::Http => servers.http.to_string(),
            },
        })
        .collect();
    Ok((Spawned { core, servers: Some(servers) }, rewritten))
}
