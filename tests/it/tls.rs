//! TLS end to end with certificates made here by rcgen: a CA, a server certificate for
//! 127.0.0.1 and localhost, a client certificate, and a second CA nobody trusts.

use firl::api::v1 as pb;
use firl::client::{Client, Connect};
use firl::server::{Running, ServeConfig, start};
use rcgen::{BasicConstraints, CertificateParams, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair};
use std::path::{Path, PathBuf};

struct Pki {
    dir: tempfile::TempDir,
}

impl Pki {
    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// Writes `ca.pem`, `server.pem`/`server.key`, `client.pem`/`client.key` (signed by
    /// the CA) and `other-ca.pem`, `other-client.pem`/`other-client.key` (signed by another).
    fn new() -> Pki {
        let pki = Pki {
            dir: tempfile::tempdir().unwrap(),
        };
        let ca = pki.ca("ca");
        let other = pki.ca("other-ca");
        pki.leaf(
            &ca,
            "server",
            &["127.0.0.1", "localhost"],
            ExtendedKeyUsagePurpose::ServerAuth,
        );
        pki.leaf(
            &ca,
            "client",
            &["firl-client"],
            ExtendedKeyUsagePurpose::ClientAuth,
        );
        pki.leaf(
            &other,
            "other-client",
            &["intruder"],
            ExtendedKeyUsagePurpose::ClientAuth,
        );
        pki
    }

    fn ca(&self, name: &str) -> Issuer<'static, KeyPair> {
        let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params
            .distinguished_name
            .push(rcgen::DnType::CommonName, format!("firl test {name}"));
        let key = KeyPair::generate().unwrap();
        let cert = params.self_signed(&key).unwrap();
        std::fs::write(self.path(&format!("{name}.pem")), cert.pem()).unwrap();
        Issuer::new(params, key)
    }

    fn leaf(
        &self,
        ca: &Issuer<'static, KeyPair>,
        name: &str,
        sans: &[&str],
        usage: ExtendedKeyUsagePurpose,
    ) {
        let mut params =
            CertificateParams::new(sans.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
        params.extended_key_usages.push(usage);
        let key = KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, ca).unwrap();
        std::fs::write(self.path(&format!("{name}.pem")), cert.pem()).unwrap();
        std::fs::write(self.path(&format!("{name}.key")), key.serialize_pem()).unwrap();
    }
}

async fn tls_server(pki: &Pki, data: &Path, client_ca: bool) -> Running {
    let mut cfg = ServeConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        data_dir: data.to_path_buf(),
        seed_builtin_skills: false,
        ..ServeConfig::default()
    };
    cfg.tls.cert_file = Some(pki.path("server.pem"));
    cfg.tls.key_file = Some(pki.path("server.key"));
    if client_ca {
        cfg.tls.client_ca_file = Some(pki.path("ca.pem"));
    }
    start(&cfg).await.unwrap()
}

/// Connects and pings; the first error (connecting or calling) as text.
async fn ping(how: &Connect) -> Result<(), String> {
    let mut c = Client::connect_with(how)
        .await
        .map_err(|e| format!("{e:#}"))?;
    c.acting
        .ping(pb::PingRequest {})
        .await
        .map(drop)
        .map_err(|e| e.to_string())
}

#[tokio::test]
async fn clients_must_trust_the_servers_ca() {
    let pki = Pki::new();
    let data = tempfile::tempdir().unwrap();
    let server = tls_server(&pki, data.path(), false).await;
    let url = format!("https://127.0.0.1:{}", server.addr.port());
    ping(&Connect::new(&url).ca(pki.path("ca.pem")))
        .await
        .unwrap();
    for (what, how) in [
        ("no CA", Connect::new(&url)),
        (
            "another CA",
            Connect::new(&url).ca(pki.path("other-ca.pem")),
        ),
        (
            "plaintext",
            Connect::new(format!("http://127.0.0.1:{}", server.addr.port())),
        ),
    ] {
        let err = ping(&how).await.expect_err(what);
        println!("{what}: refused: {err}");
    }
    server.stop().await.unwrap();
}

#[tokio::test]
async fn client_certificates_are_required_when_a_client_ca_is_set() {
    let pki = Pki::new();
    let data = tempfile::tempdir().unwrap();
    let server = tls_server(&pki, data.path(), true).await;
    let url = format!("https://127.0.0.1:{}", server.addr.port());
    let trusting = || Connect::new(&url).ca(pki.path("ca.pem"));
    ping(&trusting().identity(pki.path("client.pem"), pki.path("client.key")))
        .await
        .unwrap();
    for (what, how, cause) in [
        ("no client certificate", trusting(), "CertificateRequired"),
        (
            "a certificate from another CA",
            trusting().identity(pki.path("other-client.pem"), pki.path("other-client.key")),
            "UnknownCA",
        ),
    ] {
        let err = ping(&how).await.expect_err(what);
        assert!(err.contains(cause), "{what}: {err}");
    }
    // The signed certificate still works after the refusals.
    ping(&trusting().identity(pki.path("client.pem"), pki.path("client.key")))
        .await
        .unwrap();
    server.stop().await.unwrap();
}

#[test]
fn https_flags_need_an_https_url() {
    let err = Connect::new("http://127.0.0.1:1")
        .ca("ca.pem")
        .endpoint()
        .unwrap_err();
    assert!(err.to_string().contains("https://"), "{err}");
}

/// Tokens and TLS together: the token travels inside TLS and is still checked.
#[tokio::test]
async fn tokens_over_tls() {
    let pki = Pki::new();
    let dir = tempfile::tempdir().unwrap();
    let (token, entry) =
        firl::server::tokens::create(firl::server::auth::Role::Reader, Some("r")).unwrap();
    std::fs::write(dir.path().join("tokens"), entry.line() + "\n").unwrap();
    let mut cfg = ServeConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        data_dir: dir.path().join("data"),
        seed_builtin_skills: false,
        ..ServeConfig::default()
    };
    cfg.auth.tokens_file = Some(dir.path().join("tokens"));
    cfg.tls.cert_file = Some(pki.path("server.pem"));
    cfg.tls.key_file = Some(pki.path("server.key"));
    let server = start(&cfg).await.unwrap();
    let url = format!("https://127.0.0.1:{}", server.addr.port());
    let err = ping(&Connect::new(&url).ca(pki.path("ca.pem")))
        .await
        .unwrap_err();
    assert!(err.contains("authorization"), "{err}");
    ping(&Connect::new(&url).ca(pki.path("ca.pem")).token(token))
        .await
        .unwrap();
    server.stop().await.unwrap();
}

/// A CLI client refused by a server that wants a client certificate ends with a message and
/// its exit code, never by SIGPIPE (h2 writes with writev, which raises it on a closed socket):
/// 20 runs each without a certificate and with a foreign one.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_cli_clients_end_with_a_message_not_a_signal() {
    let pki = Pki::new();
    let data = tempfile::tempdir().unwrap();
    let server = tls_server(&pki, data.path(), true).await;
    let url = format!("https://127.0.0.1:{}", server.addr.port());
    let ca = pki.path("ca.pem");
    let (cert, key) = (pki.path("other-client.pem"), pki.path("other-client.key"));
    tokio::task::spawn_blocking(move || {
        for foreign in [false, true] {
            for _ in 0..20 {
                let mut cmd = std::process::Command::new(env!("CARGO_BIN_EXE_firl"));
                cmd.args(["health", "--server", &url, "--ca"]).arg(&ca);
                if foreign {
                    cmd.arg("--cert").arg(&cert).arg("--key").arg(&key);
                }
                let out = cmd.output().unwrap();
                let stderr = String::from_utf8_lossy(&out.stderr);
                assert!(out.status.code().is_some(), "{:?}: {stderr}", out.status);
                assert_ne!(out.status.code(), Some(0), "{stderr}");
                assert!(stderr.contains("error:"), "{:?}: {stderr}", out.status);
            }
        }
    })
    .await
    .unwrap();
    server.stop().await.unwrap();
}
