//! The store on an etcd that asks for what a production cluster does: TLS with client
//! certificates (`--client-cert-auth`, certificates made here by rcgen) and etcd's auth (a
//! user and its password, tokens that expire). Each test starts a member of its own on
//! 127.0.0.1 with Debian's etcd-server, killed when the test ends.

use super::bin::ServerProcess;
use super::etcd::etcd_binary;
use firl::records::{SkillRefRecord, TaskRecord};
use firl::store::Store;
use firl::store::etcd::{Change, EtcdOptions, EtcdTls};
use rcgen::{BasicConstraints, CertificateParams, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const ROOT_PASSWORD: &str = "root-secret-7d1f";

/// A CA, a server certificate for 127.0.0.1 and localhost and a client certificate signed by
/// it, and another CA with a client certificate of its own that etcd does not trust.
struct Pki {
    dir: tempfile::TempDir,
}

impl Pki {
    fn new() -> Pki {
        let pki = Pki {
            dir: tempfile::tempdir().unwrap(),
        };
        let ca = pki.ca("ca");
        let other = pki.ca("other-ca");
        // etcd's gateway dials its own port with the server certificate: it is a client too.
        pki.leaf(
            &ca,
            "server",
            &["127.0.0.1", "localhost"],
            &[
                ExtendedKeyUsagePurpose::ServerAuth,
                ExtendedKeyUsagePurpose::ClientAuth,
            ],
        );
        pki.leaf(
            &ca,
            "client",
            &["firl-client"],
            &[ExtendedKeyUsagePurpose::ClientAuth],
        );
        pki.leaf(
            &other,
            "other-client",
            &["firl-client"],
            &[ExtendedKeyUsagePurpose::ClientAuth],
        );
        pki
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn ca(&self, name: &str) -> Issuer<'static, KeyPair> {
        let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params
            .distinguished_name
            .push(rcgen::DnType::CommonName, format!("firl etcd test {name}"));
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
        usages: &[ExtendedKeyUsagePurpose],
    ) {
        let mut params =
            CertificateParams::new(sans.iter().map(|s| s.to_string()).collect::<Vec<_>>()).unwrap();
        params
            .distinguished_name
            .push(rcgen::DnType::CommonName, sans[0]);
        params.extended_key_usages.extend_from_slice(usages);
        let key = KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, ca).unwrap();
        std::fs::write(self.path(&format!("{name}.pem")), cert.pem()).unwrap();
        std::fs::write(self.path(&format!("{name}.key")), key.serialize_pem()).unwrap();
    }

    /// firl's `[etcd.tls]`: the CA `ca` and, when given, the client certificate `client`.
    fn tls(&self, ca: &str, client: Option<&str>) -> EtcdTls {
        EtcdTls {
            ca: self.path(&format!("{ca}.pem")),
            cert: client.map(|c| self.path(&format!("{c}.pem"))),
            key: client.map(|c| self.path(&format!("{c}.key"))),
        }
    }

    /// The same for the test's own etcd client.
    fn client_tls(&self) -> etcd_client::TlsOptions {
        let read = |name: &str| std::fs::read(self.path(name)).unwrap();
        etcd_client::TlsOptions::new()
            .ca_certificate(etcd_client::Certificate::from_pem(read("ca.pem")))
            .identity(etcd_client::Identity::from_pem(
                read("client.pem"),
                read("client.key"),
            ))
    }
}

/// One etcd member on loopback, with its data and log in a scratch dir; killed when dropped.
struct SecureEtcd {
    child: Option<Child>,
    /// `http(s)://127.0.0.1:port`.
    url: String,
    /// Every flag but `--initial-cluster-state`.
    args: Vec<std::ffi::OsString>,
    /// What the readiness check connects with (the client certificate under TLS).
    ready: etcd_client::ConnectOptions,
    dir: tempfile::TempDir,
}

impl SecureEtcd {
    /// A member with plain client URLs and `extra` flags.
    fn plain(extra: &[&str]) -> SecureEtcd {
        Self::start(None, extra)
    }

    /// A member serving clients over TLS with certificates of `pki`, asking for a client
    /// certificate signed by its CA.
    fn tls(pki: &Pki, extra: &[&str]) -> SecureEtcd {
        Self::start(Some(pki), extra)
    }

    fn start(pki: Option<&Pki>, extra: &[&str]) -> SecureEtcd {
        let mut last_log = String::new();
        for _attempt in 0..3 {
            let dir = scratch();
            let (client_port, peer_port) = (free_port(), free_port());
            let scheme = if pki.is_some() { "https" } else { "http" };
            let url = format!("{scheme}://127.0.0.1:{client_port}");
            let peer = format!("http://127.0.0.1:{peer_port}");
            let mut args: Vec<std::ffi::OsString> = Vec::new();
            let mut flag = |name: &str, value: &std::ffi::OsStr| {
                args.push(name.into());
                args.push(value.into());
            };
            flag("--name", "secure".as_ref());
            flag("--data-dir", dir.path().join("data").as_os_str());
            flag("--listen-client-urls", url.as_ref());
            flag("--advertise-client-urls", url.as_ref());
            flag("--listen-peer-urls", peer.as_ref());
            flag("--initial-advertise-peer-urls", peer.as_ref());
            flag("--initial-cluster", format!("secure={peer}").as_ref());
            flag("--logger", "zap".as_ref());
            flag("--log-level", "warn".as_ref());
            // Cheap password hashing: authentication happens on every open.
            flag("--bcrypt-cost", "4".as_ref());
            let mut ready = etcd_client::ConnectOptions::new()
                .with_connect_timeout(Duration::from_secs(2))
                .with_timeout(Duration::from_secs(2))
                .with_require_leader(true);
            if let Some(pki) = pki {
                flag("--cert-file", pki.path("server.pem").as_os_str());
                flag("--key-file", pki.path("server.key").as_os_str());
                flag("--trusted-ca-file", pki.path("ca.pem").as_os_str());
                args.push("--client-cert-auth".into());
                ready = ready.with_tls(pki.client_tls());
            }
            args.extend(extra.iter().map(|a| a.into()));
            let mut member = SecureEtcd {
                child: None,
                url,
                args,
                ready,
                dir,
            };
            if member.spawn("new") {
                return member;
            }
            // A port taken between choosing and binding, most likely: try others.
            last_log = member.log();
        }
        panic!("etcd did not start on loopback; its log:\n{last_log}")
    }

    /// Starts the process and waits (at most 30 s) until it answers.
    fn spawn(&mut self, state: &str) -> bool {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(self.dir.path().join("etcd.log"))
            .unwrap();
        let mut cmd = Command::new(etcd_binary());
        cmd.args(&self.args)
            .args(["--initial-cluster-state", state])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(log);
        // SAFETY: prctl is async-signal-safe and touches no memory of the parent.
        unsafe {
            use std::os::unix::process::CommandExt;
            // Killed with the test's thread should the test binary itself be killed.
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
                Ok(())
            });
        }
        self.child = Some(cmd.spawn().expect("etcd starts"));
        self.answers(Duration::from_secs(30))
    }

    /// Kills the member (SIGKILL) and starts it again on its data and ports.
    fn restart(&mut self) {
        self.kill();
        assert!(
            self.spawn("existing"),
            "etcd did not start again; its log:\n{}",
            self.log()
        );
    }

    fn kill(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// Whether the member answers a request through its leader within `within`.
    fn answers(&mut self, within: Duration) -> bool {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            let child = self.child.as_mut().expect("started");
            if child.try_wait().unwrap().is_some() {
                return false;
            }
            let (url, options) = (self.url.clone(), self.ready.clone());
            let answered = block(async move {
                let mut c = etcd_client::Client::connect([url], Some(options)).await?;
                c.status().await
            });
            if answered.is_ok() {
                return true;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        false
    }

    fn log(&self) -> String {
        std::fs::read_to_string(self.dir.path().join("etcd.log")).unwrap_or_default()
    }

    /// Adds user `root` with [`ROOT_PASSWORD`] and role root, and turns auth on.
    fn enable_auth(&self) {
        let (url, options) = (self.url.clone(), self.ready.clone());
        block(async move {
            let mut c = etcd_client::Client::connect([url], Some(options)).await?;
            c.user_add("root", ROOT_PASSWORD, None).await?;
            c.user_grant_role("root", "root").await?;
            c.auth_enable().await?;
            Ok::<_, etcd_client::Error>(())
        })
        .expect("auth is enabled");
    }

    /// Adds user `name` whose role may read and write only the keys under `prefix/`.
    fn add_prefix_user(&self, name: &str, password: &str, prefix: &str) {
        let (url, name, password) = (self.url.clone(), name.to_string(), password.to_string());
        let under = format!("{prefix}/");
        let root = self.ready.clone().with_user("root", ROOT_PASSWORD);
        block(async move {
            let mut c = etcd_client::Client::connect([url], Some(root)).await?;
            let role = format!("{name}-rw");
            c.role_add(role.clone()).await?;
            c.role_grant_permission(
                role.clone(),
                etcd_client::Permission::read_write(under).with_prefix(),
            )
            .await?;
            c.user_add(name.clone(), password, None).await?;
            c.user_grant_role(name, role).await?;
            Ok::<_, etcd_client::Error>(())
        })
        .expect("the user is added");
    }
}

impl Drop for SecureEtcd {
    fn drop(&mut self) {
        self.kill();
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// On tmpfs when there is one (etcd fsyncs every write).
fn scratch() -> tempfile::TempDir {
    match Path::new("/dev/shm").is_dir() {
        true => tempfile::tempdir_in("/dev/shm").unwrap(),
        false => tempfile::tempdir().unwrap(),
    }
}

/// Runs `f` on a runtime of its own, at most 20 s.
fn block<T>(
    f: impl std::future::Future<Output = Result<T, etcd_client::Error>>,
) -> Result<T, String> {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
        .block_on(async {
            match tokio::time::timeout(Duration::from_secs(20), f).await {
                Ok(answer) => answer.map_err(|e| e.to_string()),
                Err(_) => Err("no answer within 20 s".into()),
            }
        })
}

fn task(name: &str) -> TaskRecord {
    super::etcd::task_record(
        name,
        format!("{name}, stored through a secured etcd"),
        vec![SkillRefRecord {
            name: "open-red".into(),
            version: 1,
        }],
    )
}

/// Writes a task through `store` and reads it back, then again through a second store on the
/// same options (another replica, or a restart).
fn writes_and_reads(store: &Store, options: &EtcdOptions, name: &str) {
    let record = task(name);
    assert!(store.insert_task(&record).unwrap(), "{name} was new");
    assert_eq!(store.task(name).unwrap().as_ref(), Some(&record));
    let dir = tempfile::tempdir().unwrap();
    let again = Store::open_etcd(dir.path(), options).expect("opens again");
    assert_eq!(again.task(name).unwrap(), Some(record));
}

/// The error of opening a store on `options`, as `{:#}` shows it, and how long it took.
fn open_fails(options: &EtcdOptions) -> (String, Duration) {
    let dir = tempfile::tempdir().unwrap();
    let started = Instant::now();
    let err = Store::open_etcd(dir.path(), options)
        .err()
        .expect("opening is refused");
    (format!("{err:#}"), started.elapsed())
}

#[test]
fn a_store_on_etcd_with_tls_and_a_client_certificate_writes_and_reads() {
    let pki = Pki::new();
    let etcd = SecureEtcd::tls(&pki, &[]);
    let mut options = EtcdOptions::new(vec![etcd.url.clone()]);
    options.prefix = "tls".into();
    options.tls = Some(pki.tls("ca", Some("client")));
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open_etcd(dir.path(), &options).expect("opens over TLS");
    assert!(store.is_shared());
    writes_and_reads(&store, &options, "over-tls");

    // A bare host:port is https when tls is given.
    let mut bare = options.clone();
    bare.endpoints = vec![etcd.url.trim_start_matches("https://").to_string()];
    let again = Store::open_etcd(dir.path(), &bare).expect("opens a bare host:port over TLS");
    assert!(again.task("over-tls").unwrap().is_some());
}

#[test]
fn etcd_over_tls_refuses_no_client_certificate_an_untrusted_one_and_another_ca() {
    let pki = Pki::new();
    let etcd = SecureEtcd::tls(&pki, &[]);
    let mut options = EtcdOptions::new(vec![etcd.url.clone()]);
    options.prefix = "tls-refused".into();
    let cases = [
        ("no client certificate", Some(pki.tls("ca", None))),
        (
            "a client certificate of another CA",
            Some(pki.tls("ca", Some("other-client"))),
        ),
        (
            "trusting another CA than the server's",
            Some(pki.tls("other-ca", Some("client"))),
        ),
        ("no TLS at all (plain http to https)", None),
    ];
    // Concurrently: each may take up to the client's timeouts.
    let refused: Vec<(&str, String, Duration)> = std::thread::scope(|s| {
        let running: Vec<_> = cases
            .iter()
            .map(|(what, tls)| {
                let mut o = options.clone();
                o.tls = tls.clone();
                if tls.is_none() {
                    o.endpoints = vec![etcd.url.replace("https://", "http://")];
                }
                s.spawn(move || {
                    let (err, took) = open_fails(&o);
                    (*what, err, took)
                })
            })
            .collect();
        running.into_iter().map(|t| t.join().unwrap()).collect()
    });
    for (what, err, took) in &refused {
        println!("{what}: refused after {:.1} s: {err}", took.as_secs_f64());
        assert!(
            err.contains("connecting to etcd at http"),
            "{what}: the error names what failed: {err}"
        );
        assert!(
            *took < Duration::from_secs(15),
            "{what}: refused within the client's timeouts, not after {took:?}"
        );
    }
    // With everything right the same member answers: the refusals were the certificates'.
    let mut right = options.clone();
    right.tls = Some(pki.tls("ca", Some("client")));
    let dir = tempfile::tempdir().unwrap();
    Store::open_etcd(dir.path(), &right).expect("opens with the right certificates");
}

#[test]
fn a_store_on_etcd_with_auth_opens_with_its_password_and_names_a_wrong_one() {
    let etcd = SecureEtcd::plain(&[]);
    etcd.enable_auth();
    let mut options = EtcdOptions::new(vec![etcd.url.clone()]);
    options.prefix = "auth".into();
    options.user = Some("root".into());
    // Given here, the password is used as it is: FIRL_ETCD_PASSWORD is not read (the suite
    // never sets it).
    options.password = Some(ROOT_PASSWORD.into());
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open_etcd(dir.path(), &options).expect("opens as root");
    writes_and_reads(&store, &options, "as-root");

    let mut wrong = options.clone();
    wrong.password = Some("not-the-password".into());
    let (err, took) = open_fails(&wrong);
    println!(
        "wrong password: refused after {:.1} s: {err}",
        took.as_secs_f64()
    );
    assert!(err.contains("connecting to etcd at http"), "{err}");
    assert!(err.contains("authentication failed"), "{err}");
    assert!(took < Duration::from_secs(15), "{took:?}");

    let mut unknown = options.clone();
    unknown.user = Some("nobody".into());
    let (err, _) = open_fails(&unknown);
    println!("unknown user: {err}");
    assert!(err.contains("authentication failed"), "{err}");

    let mut anonymous = options.clone();
    anonymous.user = None;
    anonymous.password = None;
    let (err, _) = open_fails(&anonymous);
    println!("no user: {err}");
    assert!(err.contains("user name is empty"), "{err}");

    if std::env::var_os("FIRL_ETCD_PASSWORD").is_none() {
        let mut no_password = options.clone();
        no_password.password = None;
        let (err, took) = open_fails(&no_password);
        assert!(err.contains("FIRL_ETCD_PASSWORD"), "{err}");
        assert!(took < Duration::from_secs(1), "refused before connecting");
    }

    // A user whose role may use only its library's prefix: what a shared cluster gives firl.
    etcd.add_prefix_user("firl", "firl-secret-9a2c", "team/firl");
    let mut limited = EtcdOptions::new(vec![etcd.url.clone()]);
    limited.prefix = "team/firl".into();
    limited.user = Some("firl".into());
    limited.password = Some("firl-secret-9a2c".into());
    let store = Store::open_etcd(dir.path(), &limited).expect("opens as the prefix's user");
    writes_and_reads(&store, &limited, "as-firl");
    let mut elsewhere = limited.clone();
    elsewhere.prefix = "team/other".into();
    let (err, _) = open_fails(&elsewhere);
    println!("another prefix: {err}");
    assert!(err.contains("permission denied"), "{err}");
}

#[test]
fn an_expired_auth_token_is_renewed_and_the_store_keeps_writing() {
    const TTL_S: u64 = 2;
    let etcd = SecureEtcd::plain(&["--auth-token", "simple", "--auth-token-ttl", "2"]);
    etcd.enable_auth();
    let mut options = EtcdOptions::new(vec![etcd.url.clone()]);
    options.prefix = "ttl".into();
    options.user = Some("root".into());
    options.password = Some(ROOT_PASSWORD.into());
    let dir = tempfile::tempdir().unwrap();
    let store = Store::open_etcd(dir.path(), &options).expect("opens as root");
    assert!(store.insert_task(&task("before")).unwrap());
    // Idle past the token's TTL (etcd checks expiry every second): the token is gone.
    for round in 0..2 {
        std::thread::sleep(Duration::from_secs(TTL_S + 2));
        let name = format!("after-{round}");
        assert!(
            store.insert_task(&task(&name)).unwrap(),
            "written with a renewed token"
        );
        assert!(store.task(&name).unwrap().is_some());
    }
    assert_eq!(store.tasks().unwrap().len(), 3);
}

/// Receives from `changes` until one is the write of task `name` (or a resync, after which
/// a replica reloads everything), at most `within`.
fn sees(changes: &mut Changes, name: &str, within: Duration) -> bool {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    runtime.block_on(async {
        let deadline = tokio::time::Instant::now() + within;
        loop {
            match tokio::time::timeout_at(deadline, changes.recv()).await {
                Ok(Some(Change::Key { key, .. })) if key == name.as_bytes() => return true,
                Ok(Some(Change::Resync)) => return true,
                Ok(Some(_)) => {}
                Ok(None) | Err(_) => return false,
            }
        }
    })
}

/// Two replicas' stores on an etcd with auth, A watching: B creates the library, A opens
/// it as `firl admin` would (no rollout campaign of its own, so nothing else of A's talks to
/// etcd in the background). The member is then restarted, which forgets every simple token.
fn restarted_under_a_watch() -> (SecureEtcd, Store, Store, Changes, [tempfile::TempDir; 2]) {
    let mut etcd = SecureEtcd::plain(&["--auth-token", "simple"]);
    etcd.enable_auth();
    let mut options = EtcdOptions::new(vec![etcd.url.clone()]);
    options.prefix = "restart".into();
    options.user = Some("root".into());
    options.password = Some(ROOT_PASSWORD.into());
    let dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
    let b = Store::open_etcd(dirs[1].path(), &options).expect("B opens");
    let a = Store::open_etcd_existing(dirs[0].path(), &options).expect("A opens");
    let mut changes = a.watch().unwrap().expect("etcd is watched");
    assert!(b.insert_task(&task("before")).unwrap());
    assert!(sees(&mut changes, "before", Duration::from_secs(10)));
    etcd.restart();
    assert!(
        b.insert_task(&task("after-restart")).unwrap(),
        "B writes with a new token"
    );
    (etcd, a, b, changes, dirs)
}

type Changes = tokio::sync::mpsc::UnboundedReceiver<Change>;

/// After the restart both replicas write with new tokens, and A's watch misses nothing of
/// B's writes.
#[test]
fn stores_with_auth_keep_writing_across_an_etcd_restart() {
    let (_etcd, a, b, mut changes, _dirs) = restarted_under_a_watch();
    assert!(
        a.insert_task(&task("from-a")).unwrap(),
        "A writes with a new token"
    );
    assert!(
        sees(&mut changes, "after-restart", Duration::from_secs(10)),
        "A's watch delivers B's write made while it was reconnecting"
    );
    assert_eq!(b.tasks().unwrap().len(), 3);
    assert_eq!(a.tasks().unwrap().len(), 3);
}

/// A's watch reconnects after the restart with the token etcd forgot; etcd cancels such a
/// watch ("permission denied"), and the watch logs in again before it reopens, with no other
/// request of A's (a replica acting from its caches sends none).
#[test]
fn a_watch_with_auth_follows_changes_across_an_etcd_restart_on_its_own() {
    let (_etcd, _a, _b, mut changes, _dirs) = restarted_under_a_watch();
    assert!(
        sees(&mut changes, "after-restart", Duration::from_secs(15)),
        "A's watch goes on after the restart without other requests of A's"
    );
}

/// `firl serve --config` with an `[etcd]` table naming TLS with a client certificate and a
/// user (its password in the table: no FIRL_ETCD_PASSWORD): it seeds the built-in pool into
/// etcd and lists it over gRPC.
#[test]
fn firl_serve_with_an_etcd_table_with_tls_and_a_user_serves() {
    let pki = Pki::new();
    let etcd = SecureEtcd::tls(&pki, &[]);
    etcd.enable_auth();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("firl.toml");
    let path = |name: &str| pki.path(name).display().to_string();
    std::fs::write(
        &config,
        format!(
            "[etcd]\nendpoints = [{url:?}]\nprefix = \"served\"\nuser = \"root\"\npassword = {password:?}\n\
             [etcd.tls]\nca = {ca:?}\ncert = {cert:?}\nkey = {key:?}\n",
            url = etcd.url,
            password = ROOT_PASSWORD,
            ca = path("ca.pem"),
            cert = path("client.pem"),
            key = path("client.key"),
        ),
    )
    .unwrap();
    let data = dir.path().join("data");
    std::fs::create_dir_all(&data).unwrap();
    let server = ServerProcess::start_with(&data, &["--config", config.to_str().unwrap()]);
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    let skills = runtime.block_on(async {
        let mut client = super::service::connect(server.addr.parse().unwrap()).await;
        tokio::time::timeout(
            Duration::from_secs(20),
            client
                .skills
                .list_skills(firl::api::v1::ListSkillsRequest::default()),
        )
        .await
        .expect("answers within 20 s")
        .unwrap()
        .into_inner()
        .skills
    });
    assert_eq!(
        skills.len(),
        6,
        "the built-in pool, seeded into etcd: {skills:?}"
    );

    // What it seeded is in etcd, under its prefix, for any replica with the same table.
    let mut options = EtcdOptions::new(vec![etcd.url.clone()]);
    options.prefix = "served".into();
    options.user = Some("root".into());
    options.password = Some(ROOT_PASSWORD.into());
    options.tls = Some(pki.tls("ca", Some("client")));
    let replica = tempfile::tempdir().unwrap();
    let store = Store::open_etcd(replica.path(), &options).expect("opens");
    assert!(store.has_skills().unwrap());
    drop(server);
}
