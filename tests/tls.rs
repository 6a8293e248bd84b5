//! TLS, mTLS and bearer tokens as a client meets them: real servers on
//! 127.0.0.1 with certificates made at test time (see `common::certs`),
//! driven by tonic and reqwest over rustls. The right CA and token get
//! through; a wrong CA, an expired certificate, a missing client
//! certificate, a missing or wrong token do not, each with its own error.
//! Most servers here have no core (as while the models load): a call that
//! passes authentication then meets UNAVAILABLE, MODELS_LOADING.

mod common;

use common::certs::{Pki, TOKENS};
use common::*;
use reqwest::StatusCode;
use serde_json::Value;
use std::net::SocketAddr;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;
use tonic_types::StatusExt as _;
use wysiwyd_proto as proto;
use wysiwyd_server::{ServeConfig, Servers};

struct Server {
    tls: Option<wysiwyd_server::TlsPaths>,
    tokens: bool,
    exempt_health: bool,
}

impl Server {
    fn config(self, pki: &Pki) -> ServeConfig {
        let any: SocketAddr = "127.0.0.1:0".parse().unwrap();
        ServeConfig {
            tls: self.tls,
            auth_token_file: self.tokens.then(|| pki.tokens()),
            auth_exempt_health: self.exempt_health,
            ..ServeConfig::for_core(&test_config(), any, any)
        }
    }

    /// Bound, no core (models loading).
    async fn bind(self, pki: &Pki) -> Servers {
        wysiwyd_server::bind(self.config(pki)).await.unwrap()
    }
}

/// What a client shows: the CA it trusts and an optional client certificate.
fn client_tls(pki: &Pki, ca: &str, identity: Option<&str>) -> ClientTlsConfig {
    let tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(pki.read(ca)));
    match identity {
        Some(name) => {
            tls.identity(Identity::from_pem(pki.read(&format!("{name}.pem")), pki.read(&format!("{name}.key"))))
        }
        None => tls,
    }
}

/// Every error in the chain, lowercased: rustls' reason is a few levels down.
fn chain(e: &dyn std::error::Error) -> String {
    let mut out = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        out = format!("{out}: {s}");
        source = s.source();
    }
    out.to_lowercase()
}

async fn tls_channel(servers: &Servers, tls: ClientTlsConfig) -> Result<Channel, String> {
    let endpoint = Channel::from_shared(format!("https://{}", servers.grpc)).unwrap().tls_config(tls).unwrap();
    endpoint.connect().await.map_err(|e| chain(&e))
}

fn with_token(
    token: Option<&str>,
) -> impl FnMut(tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> + Clone {
    let value =
        token.map(|t| format!("Bearer {t}").parse::<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>().unwrap());
    move |mut req: tonic::Request<()>| {
        if let Some(v) = &value {
            req.metadata_mut().insert("authorization", v.clone());
        }
        Ok(req)
    }
}

/// gRPC health over `channel` with `token`: the status code of the call.
async fn health_call(channel: Channel, token: Option<&str>) -> Result<i32, tonic::Status> {
    let mut client = HealthClient::with_interceptor(channel, with_token(token));
    client.check(HealthCheckRequest::default()).await.map(|r| r.into_inner().status)
}

/// A unary Densify of the small synthetic frame with `token`.
async fn densify_call(channel: Channel, token: Option<&str>) -> Result<proto::DensifyResponse, tonic::Status> {
    let mut client = proto::densifier_client::DensifierClient::with_interceptor(channel, with_token(token))
        .max_decoding_message_size(proto::MAX_MESSAGE_BYTES);
    client.densify(synthetic_frame("tls").request).await.map(|r| r.into_inner())
}

fn reason(s: &tonic::Status) -> String {
    s.get_error_details().error_info().map(|i| i.reason.clone()).unwrap_or_default()
}

fn assert_unauthenticated(r: Result<impl std::fmt::Debug, tonic::Status>, want: &str) {
    let s = r.expect_err("the call got through without a valid token");
    assert_eq!((s.code(), reason(&s).as_str()), (tonic::Code::Unauthenticated, want), "{s:?}");
    for t in TOKENS {
        assert!(!s.message().contains(t), "the token is echoed: {}", s.message());
    }
}

fn https(pki: &Pki, ca: &str, identity: Option<&str>) -> reqwest::Client {
    let mut b = reqwest::Client::builder()
        .use_rustls_tls()
        .tls_built_in_root_certs(false)
        .add_root_certificate(reqwest::Certificate::from_pem(&pki.read(ca)).unwrap());
    if let Some(name) = identity {
        let mut pem = pki.read(&format!("{name}.pem"));
        pem.extend(pki.read(&format!("{name}.key")));
        b = b.identity(reqwest::Identity::from_pem(&pem).unwrap());
    }
    b.build().unwrap()
}

async fn get(client: &reqwest::Client, servers: &Servers, path: &str, token: Option<&str>) -> reqwest::Response {
    let mut req = client.get(format!("https://{}{path}", servers.http));
    if let Some(t) = token {
        req = req.bearer_auth(t);
    }
    req.send().await.unwrap()
}

/// A 401 with the RFC 6750 challenge and the usual JSON error body.
async fn assert_401(resp: reqwest::Response, want: &str) {
    assert_eq!(resp.status(), StatusCode::UNAUTHORIZED);
    let challenge = resp.headers()["www-authenticate"].to_str().unwrap().to_string();
    assert!(challenge.starts_with("Bearer realm=\"wysiwyd\""), "{challenge}");
    assert_eq!(challenge.contains("invalid_token"), want == "TOKEN_INVALID", "{challenge}");
    assert!(resp.headers().contains_key("x-request-id"));
    let text = resp.text().await.unwrap();
    for t in TOKENS {
        assert!(!text.contains(t), "the token is echoed: {text}");
    }
    let body: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(
        (body["error"]["code"].clone(), body["error"]["status"].clone()),
        (401.into(), "UNAUTHENTICATED".into())
    );
    assert_eq!(json_error_reason(&body), want, "{body}");
}

#[tokio::test]
async fn grpc_over_tls_needs_the_right_ca_and_a_token() {
    let pki = Pki::new();
    let servers =
        Server { tls: Some(pki.server_tls(false, false)), tokens: true, exempt_health: false }.bind(&pki).await;
    let channel = tls_channel(&servers, client_tls(&pki, "ca.pem", None)).await.unwrap();

    // Either token of the file gets through: health answers, a frame meets the loading models.
    for token in TOKENS {
        assert!(health_call(channel.clone(), Some(token)).await.is_ok());
        let s = densify_call(channel.clone(), Some(token)).await.unwrap_err();
        assert_eq!((s.code(), reason(&s).as_str()), (tonic::Code::Unavailable, "MODELS_LOADING"), "{s:?}");
    }
    // No token, or a wrong one: UNAUTHENTICATED on every service, health included.
    assert_unauthenticated(health_call(channel.clone(), None).await, "TOKEN_MISSING");
    assert_unauthenticated(densify_call(channel.clone(), None).await, "TOKEN_MISSING");
    assert_unauthenticated(densify_call(channel.clone(), Some("test-token-old.")).await, "TOKEN_INVALID");
    assert_unauthenticated(health_call(channel.clone(), Some(&TOKENS[0].to_uppercase())).await, "TOKEN_INVALID");
    let mut reflection = tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient::new(channel);
    let list = tonic_reflection::pb::v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(tonic_reflection::pb::v1::server_reflection_request::MessageRequest::ListServices(
            String::new(),
        )),
    };
    let answer =
        async { reflection.server_reflection_info(futures::stream::iter([list])).await?.into_inner().message().await };
    assert_unauthenticated(answer.await, "TOKEN_MISSING");

    // A client that trusts another CA refuses the server's certificate.
    let e = tls_channel(&servers, client_tls(&pki, "other-ca.pem", None)).await.unwrap_err();
    assert!(e.contains("unknownissuer") || e.contains("unknown issuer"), "{e}");
    // A plaintext client gets no gRPC answer from the TLS port.
    let plain = Channel::from_shared(format!("http://{}", servers.grpc)).unwrap().connect().await;
    if let Ok(plain) = plain {
        assert!(health_call(plain, Some(TOKENS[0])).await.is_err(), "plaintext call answered over a TLS port");
    }
    servers.shutdown().await.unwrap();
}

#[tokio::test]
async fn http_over_tls_answers_401_without_a_token() {
    let pki = Pki::new();
    let servers =
        Server { tls: Some(pki.server_tls(false, false)), tokens: true, exempt_health: false }.bind(&pki).await;
    let client = https(&pki, "ca.pem", None);

    for path in ["/health/live", "/health/ready", "/metrics", "/v1/info"] {
        assert_401(get(&client, &servers, path, None).await, "TOKEN_MISSING").await;
        assert_401(get(&client, &servers, path, Some("nope")).await, "TOKEN_INVALID").await;
    }
    let resp = client
        .post(format!("https://{}/v1/densify", servers.http))
        .header("content-type", "application/json")
        .body(request_to_json(&synthetic_frame("tls").request).to_string())
        .send()
        .await
        .unwrap();
    assert_401(resp, "TOKEN_MISSING").await;

    // With a token: what the route answers without authentication.
    assert_eq!(get(&client, &servers, "/health/live", Some(TOKENS[1])).await.status(), StatusCode::OK);
    assert_eq!(
        get(&client, &servers, "/health/ready", Some(TOKENS[0])).await.status(),
        StatusCode::SERVICE_UNAVAILABLE
    );
    assert_eq!(get(&client, &servers, "/v1/info", Some(TOKENS[0])).await.status(), StatusCode::SERVICE_UNAVAILABLE);
    let metrics = get(&client, &servers, "/metrics", Some(TOKENS[0])).await;
    assert_eq!(metrics.status(), StatusCode::OK);

    // Another CA: the handshake fails; plain HTTP to the TLS port gets no HTTP answer.
    let e = https(&pki, "other-ca.pem", None).get(format!("https://{}/health/live", servers.http)).send().await;
    let e = chain(&e.expect_err("a client of another CA got an answer"));
    assert!(e.contains("unknownissuer") || e.contains("unknown issuer"), "{e}");
    let plain = reqwest::Client::new().get(format!("http://{}/health/live", servers.http)).send().await;
    assert!(plain.is_err(), "plain HTTP answered on the TLS port: {plain:?}");
    servers.shutdown().await.unwrap();
}

#[tokio::test]
async fn health_checks_can_be_exempt_the_rest_cannot() {
    let pki = Pki::new();
    // Plain TCP: tokens do not need TLS (e.g. behind a TLS-terminating proxy).
    let servers = Server { tls: None, tokens: true, exempt_health: true }.bind(&pki).await;
    let client = reqwest::Client::new();
    let url = |p: &str| format!("http://{}{p}", servers.http);
    assert_eq!(client.get(url("/health/live")).send().await.unwrap().status(), StatusCode::OK);
    assert_eq!(client.get(url("/health/ready")).send().await.unwrap().status(), StatusCode::SERVICE_UNAVAILABLE);
    for path in ["/metrics", "/v1/info"] {
        assert_401(client.get(url(path)).send().await.unwrap(), "TOKEN_MISSING").await;
    }
    let channel = grpc_channel(&servers).await;
    assert!(health_call(channel.clone(), None).await.is_ok(), "gRPC health is exempt");
    assert_unauthenticated(densify_call(channel, None).await, "TOKEN_MISSING");
    servers.shutdown().await.unwrap();
}

#[tokio::test]
async fn mtls_requires_a_client_certificate_from_the_ca() {
    let pki = Pki::new();
    let servers =
        Server { tls: Some(pki.server_tls(false, true)), tokens: false, exempt_health: false }.bind(&pki).await;

    // gRPC: with the CA's client certificate the call goes through.
    let channel = tls_channel(&servers, client_tls(&pki, "ca.pem", Some("client"))).await.unwrap();
    assert!(health_call(channel, None).await.is_ok());
    // Without one, or with another CA's: refused (at the handshake or the first call, by TLS version).
    for identity in [None, Some("stranger")] {
        let refused = match tls_channel(&servers, client_tls(&pki, "ca.pem", identity)).await {
            Err(_) => true,
            Ok(channel) => health_call(channel, None).await.is_err(),
        };
        assert!(refused, "a client with {identity:?} got through mTLS");
    }

    // HTTP the same.
    let ok = get(&https(&pki, "ca.pem", Some("client")), &servers, "/health/live", None).await;
    assert_eq!(ok.status(), StatusCode::OK);
    for identity in [None, Some("stranger")] {
        let r = https(&pki, "ca.pem", identity).get(format!("https://{}/health/live", servers.http)).send().await;
        assert!(r.is_err(), "a client with {identity:?} got an answer: {r:?}");
    }
    servers.shutdown().await.unwrap();
}

#[tokio::test]
async fn clients_refuse_an_expired_server_certificate() {
    let pki = Pki::new();
    let servers =
        Server { tls: Some(pki.server_tls(true, false)), tokens: false, exempt_health: false }.bind(&pki).await;
    let e = tls_channel(&servers, client_tls(&pki, "ca.pem", None)).await.unwrap_err();
    assert!(e.contains("expired"), "{e}");
    let r = https(&pki, "ca.pem", None).get(format!("https://{}/health/live", servers.http)).send().await;
    let e = chain(&r.expect_err("reqwest accepted an expired certificate"));
    assert!(e.contains("expired"), "{e}");
    servers.shutdown().await.unwrap();
}

#[tokio::test]
async fn bad_files_stop_the_start_with_a_message_naming_them() {
    let pki = Pki::new();
    let write = |name: &str, text: &str| std::fs::write(pki.path(name), text).unwrap();
    write("garbage.pem", "not a certificate\n");
    write("empty-tokens", "# nothing yet\n\n");
    write("spaced-tokens", "has a space\n");
    let tls = |cert: &str, key: &str, ca: Option<&str>| wysiwyd_server::TlsPaths {
        cert: pki.path(cert),
        key: pki.path(key),
        client_ca: ca.map(|c| pki.path(c)),
    };
    let cases: Vec<(Server, &str, &str)> = vec![
        (
            Server { tls: Some(tls("missing.pem", "server.key", None)), tokens: false, exempt_health: false },
            "missing.pem",
            "cannot read the TLS certificate",
        ),
        (
            Server { tls: Some(tls("garbage.pem", "server.key", None)), tokens: false, exempt_health: false },
            "garbage.pem",
            "no PEM certificate",
        ),
        (
            Server { tls: Some(tls("server.pem", "garbage.pem", None)), tokens: false, exempt_health: false },
            "garbage.pem",
            "no usable private key",
        ),
        (
            Server { tls: Some(tls("server.pem", "client.key", None)), tokens: false, exempt_health: false },
            "client.key",
            "does not fit",
        ),
        (
            Server {
                tls: Some(tls("server.pem", "server.key", Some("missing-ca.pem"))),
                tokens: false,
                exempt_health: false,
            },
            "missing-ca.pem",
            "client CA",
        ),
        (
            Server {
                tls: Some(tls("server.pem", "server.key", Some("garbage.pem"))),
                tokens: false,
                exempt_health: false,
            },
            "garbage.pem",
            "client CA",
        ),
    ];
    for (server, file, words) in cases {
        let e =
            format!("{:#}", wysiwyd_server::bind(server.config(&pki)).await.err().expect("started with a bad file"));
        assert!(e.contains(file) && e.contains(words), "{file}: {e}");
    }
    let any: SocketAddr = "127.0.0.1:0".parse().unwrap();
    for (file, words) in [("empty-tokens", "no token"), ("spaced-tokens", "line 1"), ("absent-tokens", "cannot read")] {
        let cfg =
            ServeConfig { auth_token_file: Some(pki.path(file)), ..ServeConfig::for_core(&test_config(), any, any) };
        let e = format!("{:#}", wysiwyd_server::bind(cfg).await.err().expect("started with a bad token file"));
        assert!(e.contains(file) && e.contains(words), "{file}: {e}");
        assert!(!e.contains("has a space"), "the token file's text is shown: {e}");
    }
}

/// The whole path over TLS with a token, on both transports, then the
/// drain: a frame densified, the servers stop cleanly.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_frame_over_tls_with_a_token_then_the_drain() {
    let pki = Pki::new();
    let servers =
        Server { tls: Some(pki.server_tls(false, false)), tokens: true, exempt_health: false }.bind(&pki).await;
    let core = start_core().await;
    servers.attach(core.clone());
    wait_ready(&core).await;
    let frame = synthetic_frame("tls"); // the frame densify_call sends

    let channel = tls_channel(&servers, client_tls(&pki, "ca.pem", None)).await.unwrap();
    let resp = densify_call(channel, Some(TOKENS[1])).await.unwrap();
    check_response(&frame, &resp);

    let client = https(&pki, "ca.pem", None);
    let resp = client
        .post(format!("https://{}/v1/densify", servers.http))
        .bearer_auth(TOKENS[0])
        .header("content-type", "application/json")
        .body(request_to_json(&frame.request).to_string())
        .send()
        .await
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    check_response(&frame, &response_from_json(&resp.json().await.unwrap()));

    // The keep-alive connections of both clients stay open; the drain ends anyway.
    let http = servers.http;
    servers.shutdown().await.unwrap();
    let after = client.get(format!("https://{http}/health/live")).bearer_auth(TOKENS[0]).send().await;
    assert!(after.is_err(), "answering after the drain: {after:?}");
}
