//! `wysiwyd serve` with TLS and a token file, as an operator runs it, and
//! the CLI's clients against it: `wysiwyd health` and `wysiwyd send` with
//! `--tls-ca` and `--token-file`; a bad certificate or token file stops
//! `serve` at once with a message naming the file.

mod common;

use common::certs::{Pki, TOKENS};
use common::serve_process::ServeProcess;
use std::process::{Command, Output};
use std::time::{Duration, Instant};

fn wysiwyd(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_wysiwyd")).args(args).env("RUST_LOG", "warn").output().unwrap()
}

fn text(out: &Output) -> String {
    format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr))
}

#[test]
fn serve_refuses_bad_tls_and_token_files_naming_them() {
    let pki = Pki::new();
    std::fs::write(pki.path("empty-tokens"), "# none yet\n").unwrap();
    let serve = ["serve", "--grpc-addr", "127.0.0.1:0", "--http-addr", "127.0.0.1:0"];
    let cases: [(&[&str], &str); 3] = [
        (&["--tls-cert", &pki.str("nope.pem"), "--tls-key", &pki.str("server.key")], "nope.pem"),
        (&["--tls-cert", &pki.str("server.pem"), "--tls-key", &pki.str("client.key")], "does not fit"),
        (&["--auth-token-file", &pki.str("empty-tokens")], "empty-tokens: no token"),
    ];
    for (extra, words) in cases {
        let out = wysiwyd(&[&serve[..], extra].concat());
        assert!(!out.status.success(), "serve started with {extra:?}");
        assert!(text(&out).contains(words), "{words:?} not in:\n{}", text(&out));
    }
    // A key without its certificate is a usage error.
    let out = wysiwyd(&[&serve[..], &["--tls-key", &pki.str("server.key")]].concat());
    assert_eq!(out.status.code(), Some(2), "{}", text(&out));
}

#[cfg(unix)]
#[test]
fn health_and_send_reach_a_tls_server_with_a_token() {
    let pki = Pki::new();
    let (cert, key, tokens) = (pki.str("server.pem"), pki.str("server.key"), pki.str("tokens"));
    let env = [("WYSIWYD_TLS_CERT", cert.as_str()), ("WYSIWYD_TLS_KEY", &key), ("WYSIWYD_AUTH_TOKEN_FILE", &tokens)];
    let mut serve = ServeProcess::start(&["--drain-timeout-s", "5"], &env);
    std::fs::write(pki.path("my-token"), format!("# mine\n{}\n", TOKENS[1])).unwrap();
    let (ca, mine) = (pki.str("ca.pem"), pki.str("my-token"));
    let health = |grpc: &str, extra: &[&str]| {
        let url = format!("https://{grpc}");
        let out = wysiwyd(&[&["health", "--grpc", &url, "--timeout-ms", "3000"], extra].concat());
        (out.status.code(), String::from_utf8_lossy(&out.stdout).trim().to_string())
    };
    let until = Instant::now() + Duration::from_secs(120);
    let mut last = health(&serve.grpc, &["--tls-ca", &ca, "--token-file", &mine]);
    while last.0 != Some(0) {
        assert!(matches!(last.0, Some(1 | 4)), "unexpected probe answer {last:?}");
        assert!(Instant::now() < until, "never SERVING; the probe said {last:?}:\n{}", serve.log());
        serve.restart_if_it_lost_a_port();
        std::thread::sleep(Duration::from_millis(200));
        last = health(&serve.grpc, &["--tls-ca", &ca, "--token-file", &mine]);
    }
    let (grpc, url) = (serve.grpc.clone(), format!("https://{}", serve.grpc));
    let health = |extra: &[&str]| health(&grpc, extra);
    // No token: exit 5, UNAUTHENTICATED; another CA: unreachable (the handshake fails).
    let (code, line) = health(&["--tls-ca", &ca]);
    assert_eq!(code, Some(5), "{line}");
    assert!(line.starts_with("ERROR") && line.contains("needs a bearer token"), "{line}");
    let (code, line) = health(&["--tls-ca", &pki.str("other-ca.pem"), "--token-file", &mine]);
    assert_eq!(code, Some(4), "{line}");

    // `send` with the token in the environment; the plain URL turns https with --tls-ca.
    let out = Command::new(env!("CARGO_BIN_EXE_wysiwyd"))
        .args(["send", "--reference", "--grpc", &format!("http://{grpc}"), "--tls-ca", &ca])
        .env("WYSIWYD_TOKEN", TOKENS[0])
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(out.status.success() && text(&out).contains("virtual points in all"), "{}", text(&out));
    // Without the token it fails naming the refusal, not with "not ready within" after the connect timeout.
    let out = wysiwyd(&["send", "--reference", "--grpc", &url, "--tls-ca", &ca]);
    assert!(!out.status.success() && text(&out).contains("bearer token"), "{}", text(&out));

    serve.terminate();
    let code = serve.wait_exit(Duration::from_secs(30));
    assert!(code.success(), "serve exited with {code:?} after SIGTERM:\n{}", serve.log());
}
