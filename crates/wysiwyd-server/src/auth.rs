//! Bearer-token authentication, one checker for both transports: a tonic
//! interceptor on each gRPC service and an axum middleware on the HTTP
//! routes (see `server` and `http`).
//!
//! The token file holds one or more tokens, one per line; blank lines and
//! lines starting with `#` are skipped, so a rotation can list the old and
//! the new token side by side. A call must send `authorization: Bearer
//! <token>` (the scheme in any case). Tokens are compared in constant time
//! (`subtle`) against every token, so the time taken says nothing about how
//! much of a token matched or which one; only a token's length can show.
//! Tokens never reach a log or an error message.
//!
//! What needs a token: everything (the Densifier, reflection, `/v1/densify`,
//! `/v1/info`, `/metrics`), and health too unless the server exempts it
//! (`--auth-exempt-health`: gRPC health, `/health/live`, `/health/ready`),
//! for probes that cannot send headers.

use crate::status::{TOKEN_INVALID, TOKEN_MISSING};
use anyhow::Context as _;
use std::path::Path;
use std::sync::Arc;
use subtle::ConstantTimeEq as _;
use wysiwyd_core::error::Error;

/// The accepted tokens, and whether health checks are exempt.
#[derive(Clone)]
pub struct Auth {
    tokens: Arc<[Box<[u8]>]>,
    exempt_health: bool,
}

impl std::fmt::Debug for Auth {
    // Never the tokens themselves.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Auth").field("tokens", &self.tokens.len()).field("exempt_health", &self.exempt_health).finish()
    }
}

/// A token is visible ASCII without spaces: what fits in a header value
/// after `Bearer ` and survives copying between files.
fn valid_token(t: &str) -> bool {
    t.bytes().all(|b| b.is_ascii_graphic())
}

impl Auth {
    /// Parses a token file's text (see the module docs). No token at all
    /// is an error: a server started with a token file must need a token.
    pub fn parse(text: &str, exempt_health: bool) -> Result<Auth, String> {
        let mut tokens = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let t = line.trim();
            if t.is_empty() || t.starts_with('#') {
                continue;
            }
            if !valid_token(t) {
                // The line number only: the text may be a real token.
                return Err(format!("line {}: a token must be visible ASCII without spaces", i + 1));
            }
            tokens.push(Box::from(t.as_bytes()));
        }
        if tokens.is_empty() {
            return Err("no token in it (only blank lines and # comments)".into());
        }
        Ok(Auth { tokens: tokens.into(), exempt_health })
    }

    /// Reads and parses `path`; the error names the file.
    pub fn load(path: &Path, exempt_health: bool) -> anyhow::Result<Auth> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read the auth token file {}", path.display()))?;
        Auth::parse(&text, exempt_health).map_err(|e| anyhow::anyhow!("the auth token file {}: {e}", path.display()))
    }

    /// How many tokens are accepted (for the start-up log).
    pub fn token_count(&self) -> usize {
        self.tokens.len()
    }

    /// Checks an `authorization` header's value: Ok for a known bearer
    /// token, else UNAUTHENTICATED with reason TOKEN_MISSING or TOKEN_INVALID.
    pub fn check(&self, authorization: Option<&[u8]>) -> Result<(), Error> {
        let Some(value) = authorization else {
            return Err(Error::unauthenticated(
                "this server needs a bearer token: send `authorization: Bearer <token>`",
            )
            .with_reason(TOKEN_MISSING));
        };
        let Some(token) = bearer(value) else {
            return Err(
                Error::unauthenticated("the authorization header is not `Bearer <token>`").with_reason(TOKEN_MISSING)
            );
        };
        // Every token is compared, whichever matches.
        let known = self.tokens.iter().fold(subtle::Choice::from(0), |acc, t| acc | (**t).ct_eq(token));
        if bool::from(known) {
            Ok(())
        } else {
            Err(Error::unauthenticated("the bearer token is not valid").with_reason(TOKEN_INVALID))
        }
    }

    /// Whether a health check (gRPC health, `/health/*`) needs a token.
    pub fn covers_health(&self) -> bool {
        !self.exempt_health
    }
}

/// The gRPC interceptor of one service (`health`: the health service);
/// without `auth` it lets every call through.
pub fn interceptor(auth: Option<&Auth>, health: bool) -> GrpcAuth {
    GrpcAuth { auth: auth.filter(|a| !health || a.covers_health()).cloned() }
}

/// The token of `Bearer <token>` (scheme case-insensitive, RFC 7235).
fn bearer(value: &[u8]) -> Option<&[u8]> {
    let (scheme, rest) = value.split_at_checked(6)?;
    if !scheme.eq_ignore_ascii_case(b"bearer") || rest.first() != Some(&b' ') {
        return None;
    }
    let token = rest.trim_ascii();
    (!token.is_empty()).then_some(token)
}

/// A tonic interceptor: UNAUTHENTICATED with the usual details (see
/// `status`) before the service sees the call.
#[derive(Clone, Debug)]
pub struct GrpcAuth {
    auth: Option<Auth>,
}

impl tonic::service::Interceptor for GrpcAuth {
    fn call(&mut self, request: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        let Some(auth) = &self.auth else { return Ok(request) };
        let header = request.metadata().get("authorization").map(|v| v.as_bytes());
        match auth.check(header) {
            Ok(()) => Ok(request),
            Err(e) => Err(crate::status::to_status(&e)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn h(value: &str) -> Option<&[u8]> {
        Some(value.as_bytes())
    }

    #[test]
    fn token_files_skip_blanks_and_comments() {
        let auth = Auth::parse("# rotated 2026-12\n\n  old-token \nnew.token_2\n#gone\n", false).unwrap();
        assert_eq!(auth.token_count(), 2);
        assert!(auth.check(h("Bearer old-token")).is_ok());
        assert!(auth.check(h("bearer new.token_2")).is_ok());
        assert!(auth.check(h("BEARER  new.token_2 ")).is_ok());
        assert!(Auth::parse("# only a comment\n\n", false).unwrap_err().contains("no token"));
        assert!(Auth::parse("", false).is_err());
        let e = Auth::parse("ok\nwith space\n", false).unwrap_err();
        assert!(e.starts_with("line 2:") && !e.contains("space\""), "{e}");
    }

    #[test]
    fn missing_and_wrong_tokens_have_their_reasons() {
        let auth = Auth::parse("s3cret\n", false).unwrap();
        assert_eq!(auth.check(None).unwrap_err().reason, TOKEN_MISSING);
        assert_eq!(auth.check(h("Basic czNjcmV0")).unwrap_err().reason, TOKEN_MISSING);
        assert_eq!(auth.check(h("Bearer")).unwrap_err().reason, TOKEN_MISSING);
        assert_eq!(auth.check(h("Bearer ")).unwrap_err().reason, TOKEN_MISSING);
        assert_eq!(auth.check(h("Bearers3cret")).unwrap_err().reason, TOKEN_MISSING);
        let wrong = auth.check(h("Bearer s3cre")).unwrap_err();
        assert_eq!((wrong.kind, wrong.reason), (wysiwyd_core::error::ErrorKind::Unauthenticated, TOKEN_INVALID));
        assert_eq!(auth.check(h("Bearer s3cret2")).unwrap_err().reason, TOKEN_INVALID);
        // Neither the token sent nor the one expected is echoed.
        assert!(!wrong.message.contains("s3cre"));
        assert!(!format!("{auth:?}").contains("s3cret"));
    }

    #[test]
    fn the_health_interceptor_skips_only_when_exempt() {
        use tonic::service::Interceptor as _;
        let exempt = Auth::parse("t\n", true).unwrap();
        assert!(interceptor(Some(&exempt), true).call(tonic::Request::new(())).is_ok());
        let s = interceptor(Some(&exempt), false).call(tonic::Request::new(())).unwrap_err();
        assert_eq!(s.code(), tonic::Code::Unauthenticated);
        let strict = Auth::parse("t\n", false).unwrap();
        assert!(interceptor(Some(&strict), true).call(tonic::Request::new(())).is_err());
        let mut req = tonic::Request::new(());
        req.metadata_mut().insert("authorization", "Bearer t".parse().unwrap());
        assert!(interceptor(Some(&strict), true).call(req).is_ok());
        assert!(interceptor(None, false).call(tonic::Request::new(())).is_ok());
    }
}
