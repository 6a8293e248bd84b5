//! The real `wysiwyd serve` binary as a child process on free loopback
//! ports: started, waited for until ready, signalled, and reaped, with its
//! log (stderr) kept for the assertions.

use std::io::{Read, Write};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// Two distinct ports that were free a moment ago (both held while they
/// are picked, so they differ).
pub fn free_ports() -> (u16, u16) {
    let bind = || std::net::TcpListener::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
    let (a, b) = (bind(), bind());
    let port = |l: &std::net::TcpListener| l.local_addr().map(|a| a.port()).unwrap_or_else(|e| panic!("{e}"));
    (port(&a), port(&b))
}

/// One running `wysiwyd serve`. Killed when dropped (a failing test
/// leaves no server behind).
pub struct ServeProcess {
    child: Option<Child>,
    pub grpc: String,
    pub http: String,
    log: std::path::PathBuf,
    _dir: tempfile::TempDir,
    /// The flags and environment it was started with, for a restart on
    /// other ports ([`Self::wait_ready`]).
    extra: Vec<String>,
    env: Vec<(String, String)>,
    /// Processes started so far.
    starts: u32,
}

/// Starts before a port race gives up: a port picked free can be taken by
/// another test's socket before the server binds it.
const BIND_ATTEMPTS: u32 = 3;

impl ServeProcess {
    /// Starts `wysiwyd serve` with `extra` flags and environment `env`.
    pub fn start(extra: &[&str], env: &[(&str, &str)]) -> ServeProcess {
        let extra: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        let env: Vec<(String, String)> = env.iter().map(|(k, v)| (k.to_string(), v.to_string())).collect();
        let (grpc, http) = free_ports();
        let (grpc, http) = (format!("127.0.0.1:{grpc}"), format!("127.0.0.1:{http}"));
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let log = dir.path().join("serve.log");
        let mut s = ServeProcess { child: None, grpc, http, log, _dir: dir, extra, env, starts: 1 };
        s.spawn();
        s
    }

    fn spawn(&mut self) {
        let file = std::fs::File::create(&self.log).unwrap_or_else(|e| panic!("{e}"));
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_wysiwyd"));
        cmd.args(["serve", "--grpc-addr", &self.grpc, "--http-addr", &self.http]).args(&self.extra);
        cmd.env("RUST_LOG", "info").stdout(Stdio::null()).stderr(file);
        for (k, v) in &self.env {
            cmd.env(k, v);
        }
        self.child = Some(cmd.spawn().unwrap_or_else(|e| panic!("cannot run wysiwyd serve: {e}")));
    }

    pub fn pid(&self) -> u32 {
        self.child.as_ref().map_or(0, Child::id)
    }

    pub fn grpc_url(&self) -> String {
        format!("http://{}", self.grpc)
    }

    pub fn http_url(&self, path: &str) -> String {
        format!("http://{}{path}", self.http)
    }

    /// `GET path` over a fresh connection: the status line and body, or
    /// `None` when nothing listens.
    pub fn get(&self, path: &str) -> Option<(u16, String)> {
        let mut s = std::net::TcpStream::connect(&self.http).ok()?;
        s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
        write!(s, "GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").ok()?;
        let mut out = String::new();
        s.read_to_string(&mut out).ok()?;
        let code = out.split(' ').nth(1)?.parse().ok()?;
        let body = out.split_once("\r\n\r\n").map_or(String::new(), |(_, b)| b.to_string());
        Some((code, body))
    }

    /// Waits (up to 120 s: a debug build loads and warms both models) for
    /// `/health/ready` to say 200.
    /// A server that could not bind its picked ports is started again on
    /// others, up to [`BIND_ATTEMPTS`] times in all.
    pub fn wait_ready(&mut self) {
        let until = Instant::now() + Duration::from_secs(120);
        while self.get("/health/ready").map(|(c, _)| c) != Some(200) {
            self.restart_if_it_lost_a_port();
            assert!(Instant::now() < until, "serve was not ready within 120 s:\n{}", self.log());
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// For a readiness loop of the caller's own (a TLS server, a gRPC
    /// probe): a server that exited because a picked port was taken is
    /// started again on others, up to [`BIND_ATTEMPTS`] starts in all; one
    /// that exited for another reason fails the test with its log.
    pub fn restart_if_it_lost_a_port(&mut self) {
        let Some(status) = self.child.as_mut().and_then(|c| c.try_wait().ok().flatten()) else { return };
        let log = self.log();
        if log.contains("Address already in use") && self.starts < BIND_ATTEMPTS {
            self.starts += 1;
            let (grpc, http) = free_ports();
            (self.grpc, self.http) = (format!("127.0.0.1:{grpc}"), format!("127.0.0.1:{http}"));
            self.spawn();
            return;
        }
        panic!("serve exited with {status:?} before it was ready:\n{log}");
    }

    /// Sends SIGTERM.
    pub fn terminate(&self) {
        let status = Command::new("kill").args(["-TERM", &self.pid().to_string()]).status();
        assert!(status.map(|s| s.success()).unwrap_or(false), "could not send SIGTERM");
    }

    /// Waits up to `limit` for the process to exit (killing it after).
    pub fn wait_exit(&mut self, limit: Duration) -> ExitStatus {
        let until = Instant::now() + limit;
        let Some(child) = self.child.as_mut() else { panic!("already reaped") };
        loop {
            if let Ok(Some(status)) = child.try_wait() {
                self.child = None;
                return status;
            }
            if Instant::now() > until {
                let _ = child.kill();
                panic!("serve did not exit within {limit:?}:\n{}", self.log());
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// What the server logged so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for ServeProcess {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}
