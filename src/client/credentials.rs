//! What a client shows a TLS + token server: the CA to trust, an optional
//! client certificate (mTLS) and the bearer token. `wysiwyd send`,
//! `wysiwyd health` and the bench share these flags.

use anyhow::Context as _;
use clap::Args;
use std::path::{Path, PathBuf};
use tonic::metadata::{Ascii, MetadataValue};
use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};

#[derive(Args, Debug, Clone, Default)]
pub struct CredentialArgs {
    /// PEM CA(s) to verify the server's certificate with: connect over TLS (the URL's scheme turns https).
    #[arg(long, env = "WYSIWYD_TLS_CA")]
    pub tls_ca: Option<PathBuf>,

    /// PEM client certificate for a server that requires one (mTLS; with --tls-client-key).
    #[arg(long, env = "WYSIWYD_TLS_CLIENT_CERT", requires = "tls_client_key")]
    pub tls_client_cert: Option<PathBuf>,

    /// PEM private key of --tls-client-cert.
    #[arg(long, env = "WYSIWYD_TLS_CLIENT_KEY", requires = "tls_client_cert")]
    pub tls_client_key: Option<PathBuf>,

    /// File whose first token line (blank lines and # comments skipped) is sent as `authorization: Bearer`.
    #[arg(long, env = "WYSIWYD_TOKEN_FILE", conflicts_with = "token")]
    pub token_file: Option<PathBuf>,

    /// The bearer token itself (prefer the environment or --token-file: arguments show in `ps`).
    #[arg(long, env = "WYSIWYD_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
}

/// The loaded credentials: TLS settings for the endpoint, the token for every call.
#[derive(Clone, Debug, Default)]
pub struct Credentials {
    tls: Option<ClientTlsConfig>,
    token: Option<MetadataValue<Ascii>>,
}

fn read(path: &Path, what: &str) -> anyhow::Result<Vec<u8>> {
    std::fs::read(path).with_context(|| format!("cannot read the {what} {}", path.display()))
}

/// The first token of a token file's text (the server's file format).
fn first_token(text: &str) -> Option<&str> {
    text.lines().map(str::trim).find(|l| !l.is_empty() && !l.starts_with('#'))
}

fn bearer(token: &str) -> anyhow::Result<MetadataValue<Ascii>> {
    // The error must not show the token.
    format!("Bearer {token}").parse().map_err(|_| anyhow::anyhow!("the token is not visible ASCII"))
}

impl CredentialArgs {
    pub fn load(&self) -> anyhow::Result<Credentials> {
        anyhow::ensure!(
            self.tls_client_cert.is_none() || self.tls_ca.is_some(),
            "--tls-client-cert needs --tls-ca (the CA of the server's certificate)"
        );
        let tls = match &self.tls_ca {
            None => None,
            Some(ca) => {
                let mut tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(read(ca, "TLS CA")?));
                if let (Some(cert), Some(key)) = (&self.tls_client_cert, &self.tls_client_key) {
                    let identity =
                        Identity::from_pem(read(cert, "TLS client certificate")?, read(key, "TLS client key")?);
                    tls = tls.identity(identity);
                }
                Some(tls)
            }
        };
        let token = match (&self.token_file, &self.token) {
            (Some(path), _) => {
                let text = String::from_utf8(read(path, "token file")?)
                    .map_err(|_| anyhow::anyhow!("the token file {} is not UTF-8", path.display()))?;
                let token =
                    first_token(&text).with_context(|| format!("the token file {} holds no token", path.display()))?;
                Some(bearer(token).with_context(|| format!("the token file {}", path.display()))?)
            }
            (None, Some(token)) => Some(bearer(token.trim())?),
            (None, None) => None,
        };
        Ok(Credentials { tls, token })
    }
}

impl Credentials {
    /// Whether the connection is TLS.
    pub fn is_tls(&self) -> bool {
        self.tls.is_some()
    }

    /// `url` with the scheme TLS needs (http:// turns https://); as given without TLS.
    pub fn url(&self, url: &str) -> String {
        match url.strip_prefix("http://") {
            Some(rest) if self.is_tls() => format!("https://{rest}"),
            _ => url.to_string(),
        }
    }

    /// The endpoint of `url` (see [`Credentials::url`]), with TLS set up when asked for.
    pub fn endpoint(&self, url: &str) -> anyhow::Result<Endpoint> {
        let endpoint = Endpoint::from_shared(self.url(url)).with_context(|| format!("bad address {url}"))?;
        match &self.tls {
            Some(tls) => endpoint.tls_config(tls.clone()).context("setting up TLS"),
            None => Ok(endpoint),
        }
    }

    /// The interceptor that adds the bearer token (if any) to every call.
    pub fn interceptor(&self) -> BearerToken {
        BearerToken(self.token.clone())
    }
}

/// Adds `authorization: Bearer <token>` to each call (nothing without a token).
#[derive(Clone, Debug)]
pub struct BearerToken(Option<MetadataValue<Ascii>>);

impl tonic::service::Interceptor for BearerToken {
    fn call(&mut self, mut request: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        if let Some(token) = &self.0 {
            request.metadata_mut().insert("authorization", token.clone());
        }
        Ok(request)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_first_token_line_is_sent() {
        assert_eq!(first_token("# comment\n\n  abc \ndef\n"), Some("abc"));
        assert_eq!(first_token("# only\n"), None);
    }

    #[test]
    fn the_scheme_follows_tls() {
        let plain = Credentials::default();
        assert_eq!(plain.url("http://h:1"), "http://h:1");
        assert_eq!(plain.url("https://h:1"), "https://h:1");
        let tls = Credentials { tls: Some(ClientTlsConfig::new()), token: None };
        assert_eq!(tls.url("http://127.0.0.1:50051"), "https://127.0.0.1:50051");
        assert_eq!(tls.url("https://h:1"), "https://h:1");
    }
}
