//! The real `wysiwyd serve` binary as a child process on free loopback
//! ports: started, waited for until ready, signalled, and reaped, with its
//! log (stderr) kept for the assertions.

use std::io::{Read, Write};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// A port that was free a moment ago.
pub fn free_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap_or_else(|e| panic!("{e}"));
    l.local_addr().map(|a| a.port()).unwrap_or_else(|e| panic!("{e}"))
}

/// One running `wysiwyd serve`. Killed when dropped (a failing test
/// leaves no server behind).
pub struct ServeProcess {
    child: Option<Child>,
    pub grpc: String,
    pub http: String,
    log: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

impl ServeProcess {
    /// Starts `wysiwyd serve` with `extra` flags and environment `env`.
    pub fn start(extra: &[&str], env: &[(&str, &str)]) -> ServeProcess {
        let (grpc, http) = (format!("127.0.0.1:{}", free_port()), format!("127.0.0.1:{}", free_port()));
        let dir = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let log = dir.path().join("serve.log");
        let file = std::fs::File::create(&log).unwrap_or_else(|e| panic!("{e}"));
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_wysiwyd"));
        cmd.args(["serve", "--grpc-addr", &grpc, "--http-addr", &http]).args(extra);
        cmd.env("RUST_LOG", "info").stdout(Stdio::null()).stderr(file);
        for (k, v) in env {
            cmd.env(k, v);
        }
        let child = cmd.spawn().unwrap_or_else(|e| panic!("cannot run wysiwyd serve: {e}"));
        ServeProcess { child: Some(child), grpc, http, log, _dir: dir }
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
    pub fn wait_ready(&mut self) {
        let until = Instant::now() + Duration::from_secs(120);
        while self.get("/health/ready").map(|(c, _)| c) != Some(200) {
            if let Some(status) = self.child.as_mut().and_then(|c| c.try_wait().ok().flatten()) {
                panic!("serve exited with {status:?} before it was ready:\n{}", self.log());
            }
            assert!(Instant::now() < until, "serve was not ready within 120 s:\n{}", self.log());
            std::thread::sleep(Duration::from_millis(100));
        }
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
