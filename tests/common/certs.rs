//! Certificates made at test time (rcgen), written into a temporary folder:
//! a CA, a server certificate for 127.0.0.1 and localhost, a client
//! certificate, an expired server certificate and a second, unrelated CA
//! with a client certificate of its own. Nothing here is ever committed.

use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair, KeyUsagePurpose,
};
use std::path::{Path, PathBuf};
use wysiwyd_server::TlsPaths;

/// The bearer tokens of the test token file (two, as after a rotation).
pub const TOKENS: [&str; 2] = ["test-token-old.1", "test-token-new.2"];

/// The files of one test's PKI.
pub struct Pki {
    pub dir: tempfile::TempDir,
}

fn ca(name: &str) -> (String, Issuer<'static, KeyPair>) {
    let key = KeyPair::generate().unwrap();
    let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
    params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    params.distinguished_name.push(DnType::CommonName, name);
    params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign, KeyUsagePurpose::DigitalSignature];
    let cert = params.self_signed(&key).unwrap();
    (cert.pem(), Issuer::new(params, key))
}

/// A leaf signed by `issuer`: (certificate PEM, key PEM).
fn leaf(
    issuer: &Issuer<'_, KeyPair>,
    names: &[&str],
    usage: ExtendedKeyUsagePurpose,
    expired: bool,
) -> (String, String) {
    let key = KeyPair::generate().unwrap();
    let mut params = CertificateParams::new(names.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
    params.distinguished_name.push(DnType::CommonName, names.first().copied().unwrap_or("client"));
    params.extended_key_usages = vec![usage];
    if expired {
        params.not_before = rcgen::date_time_ymd(2020, 1, 1);
        params.not_after = rcgen::date_time_ymd(2021, 1, 1);
    }
    let cert = params.signed_by(&key, issuer).unwrap();
    (cert.pem(), key.serialize_pem())
}

impl Pki {
    /// Generates everything and writes it (names: see the accessors).
    pub fn new() -> Pki {
        let dir = tempfile::tempdir().unwrap();
        let write = |name: &str, text: &str| std::fs::write(dir.path().join(name), text).unwrap();
        let (ca_pem, issuer) = ca("wysiwyd test CA");
        let (other_pem, other) = ca("some other CA");
        let server = ["127.0.0.1", "localhost"];
        let (cert, key) = leaf(&issuer, &server, ExtendedKeyUsagePurpose::ServerAuth, false);
        let (expired, expired_key) = leaf(&issuer, &server, ExtendedKeyUsagePurpose::ServerAuth, true);
        let (client, client_key) = leaf(&issuer, &["client"], ExtendedKeyUsagePurpose::ClientAuth, false);
        let (stranger, stranger_key) = leaf(&other, &["stranger"], ExtendedKeyUsagePurpose::ClientAuth, false);
        write("ca.pem", &ca_pem);
        write("other-ca.pem", &other_pem);
        write("server.pem", &cert);
        write("server.key", &key);
        write("expired.pem", &expired);
        write("expired.key", &expired_key);
        write("client.pem", &client);
        write("client.key", &client_key);
        write("stranger.pem", &stranger);
        write("stranger.key", &stranger_key);
        write("tokens", &format!("# test tokens\n\n{}\n  {}  \n", TOKENS[0], TOKENS[1]));
        Pki { dir }
    }

    pub fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    pub fn read(&self, name: &str) -> Vec<u8> {
        std::fs::read(self.path(name)).unwrap()
    }

    pub fn str(&self, name: &str) -> String {
        self.path(name).to_str().unwrap().to_string()
    }

    /// The server's TLS files (`expired`: the expired certificate; `mutual`: require client certificates).
    pub fn server_tls(&self, expired: bool, mutual: bool) -> TlsPaths {
        let (cert, key) = if expired { ("expired.pem", "expired.key") } else { ("server.pem", "server.key") };
        TlsPaths { cert: self.path(cert), key: self.path(key), client_ca: mutual.then(|| self.path("ca.pem")) }
    }

    pub fn tokens(&self) -> PathBuf {
        self.path("tokens")
    }

    pub fn dir(&self) -> &Path {
        self.dir.path()
    }
}
