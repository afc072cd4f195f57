//! The deployment files agree with the server: the Kubernetes ConfigMap's firl.toml is a
//! config `firl serve` accepts (tokens on, listening beyond loopback), the StatefulSet passes
//! the same settings and waits longer than the bounded shutdown before SIGKILL, and so does
//! the systemd unit. (`.ci/run` also validates the manifests against Kubernetes' schemas.)

use firl::server::ServeConfig;

/// The lines of a YAML block scalar `key: |` at `indent` spaces, de-indented.
fn block_scalar(yaml: &str, key: &str, indent: usize) -> String {
    let mut lines = yaml.lines().skip_while(|l| l.trim() != format!("{key}: |"));
    lines.next().expect("the block's key");
    let pad = " ".repeat(indent);
    lines
        .take_while(|l| l.is_empty() || l.starts_with(&pad))
        .map(|l| l.get(indent..).unwrap_or(""))
        .collect::<Vec<_>>()
        .join("\n")
}

/// The value of the first `key: value` line (trimmed, unquoted).
fn scalar<'a>(yaml: &'a str, key: &str) -> &'a str {
    yaml.lines()
        .find_map(|l| l.trim().strip_prefix(&format!("{key}:")))
        .unwrap_or_else(|| panic!("no {key} in the manifest"))
        .trim()
        .trim_matches('"')
}

/// The `value:` following `- name: NAME` in the StatefulSet's env list.
fn env_value<'a>(yaml: &'a str, name: &str) -> &'a str {
    let mut lines = yaml.lines();
    lines
        .find(|l| l.trim() == format!("- name: {name}"))
        .unwrap_or_else(|| panic!("no env {name}"));
    scalar(lines.next().expect("its value"), "value")
}

#[test]
fn kubernetes_manifests_agree_with_the_server() {
    let configmap = include_str!("../../deploy/k8s/configmap.yaml");
    let statefulset = include_str!("../../deploy/k8s/statefulset.yaml");
    let secret = include_str!("../../deploy/k8s/secret.yaml");
    let cfg = ServeConfig::from_toml(&block_scalar(configmap, "firl.toml", 4)).unwrap();
    cfg.validate().unwrap();
    assert!(!cfg.listen.ip().is_loopback());
    let tokens = cfg.auth.tokens_file.clone().expect("tokens on");
    // Without the tokens file the same config is refused (fail closed).
    let mut open = cfg.clone();
    open.auth.tokens_file = None;
    assert!(open.validate().is_err());

    // The StatefulSet's environment (which overrides the file) says the same.
    assert_eq!(
        env_value(statefulset, "FIRL_LISTEN"),
        cfg.listen.to_string()
    );
    assert_eq!(
        env_value(statefulset, "FIRL_DATA_DIR"),
        cfg.data_dir.to_str().unwrap()
    );
    assert_eq!(
        env_value(statefulset, "FIRL_TOKENS_FILE"),
        tokens.to_str().unwrap()
    );
    // The Secret's key, mounted where the tokens file is read.
    let mount = tokens.parent().unwrap().to_str().unwrap();
    assert!(statefulset.contains(&format!("mountPath: {mount}")));
    assert!(secret.contains(&format!(
        "{}: |",
        tokens.file_name().unwrap().to_str().unwrap()
    )));
    // As committed, the Secret holds no token, which the server refuses to start on.
    let committed = block_scalar(secret, "tokens", 4);
    let err = firl::server::tokens::Tokens::parse(&committed).unwrap_err();
    assert!(err.to_string().contains("no tokens"), "{err}");
    // The kubelet waits longer than the bounded shutdown (grace + 1 s).
    let kill_after: u64 = scalar(statefulset, "terminationGracePeriodSeconds")
        .parse()
        .unwrap();
    assert!(kill_after > cfg.shutdown_grace_seconds + 1, "{kill_after}");
    // Probes use grpc.health.v1 on the gRPC port.
    let port = cfg.listen.port().to_string();
    assert_eq!(scalar(statefulset, "containerPort"), port);
    assert_eq!(
        statefulset
            .matches("grpc:\n              port: 50051")
            .count(),
        3
    );
}

#[test]
fn the_systemd_unit_waits_longer_than_the_bounded_shutdown() {
    let unit = include_str!("../../deploy/firl.service");
    let stop: u64 = unit
        .lines()
        .find_map(|l| l.strip_prefix("TimeoutStopSec="))
        .expect("TimeoutStopSec")
        .parse()
        .unwrap();
    let grace = ServeConfig::default().shutdown_grace_seconds;
    assert!(stop > grace + 1, "TimeoutStopSec={stop}, grace {grace}");
}

#[test]
fn the_cluster_manifests_agree_with_the_server_and_with_etcd() {
    let configmap = include_str!("../../deploy/k8s-cluster/configmap.yaml");
    let deployment = include_str!("../../deploy/k8s-cluster/deployment.yaml");
    let etcd = include_str!("../../deploy/k8s-cluster/etcd.yaml");
    let cfg = ServeConfig::from_toml(&block_scalar(configmap, "firl.toml", 4)).unwrap();
    cfg.validate().unwrap();
    let store = cfg
        .etcd
        .clone()
        .expect("the replicas share a library in etcd");
    // Every member of the StatefulSet, by the name its headless Service gives it, and nothing
    // else; the members' own initial cluster names the same pods.
    let members: usize = scalar(etcd, "replicas").parse().unwrap();
    let expected: Vec<String> = (0..members)
        .map(|i| format!("http://etcd-{i}.etcd:2379"))
        .collect();
    assert_eq!(store.endpoints, expected);
    let initial = (0..members)
        .map(|i| format!("etcd-{i}=http://etcd-{i}.etcd:2380"))
        .collect::<Vec<_>>()
        .join(",");
    assert!(
        etcd.contains(&format!("--initial-cluster={initial}")),
        "{initial}"
    );
    assert!(etcd.contains("--auto-compaction-retention="));
    // The Deployment runs several replicas on that config, its environment agreeing with it.
    let replicas: usize = scalar(deployment, "replicas").parse().unwrap();
    assert!(replicas >= 2, "{replicas}");
    assert_eq!(env_value(deployment, "FIRL_LISTEN"), cfg.listen.to_string());
    assert_eq!(
        env_value(deployment, "FIRL_DATA_DIR"),
        cfg.data_dir.to_str().unwrap()
    );
    let tokens = cfg.auth.tokens_file.clone().expect("tokens on");
    assert_eq!(
        env_value(deployment, "FIRL_TOKENS_FILE"),
        tokens.to_str().unwrap()
    );
    let kill_after: u64 = scalar(deployment, "terminationGracePeriodSeconds")
        .parse()
        .unwrap();
    assert!(kill_after > cfg.shutdown_grace_seconds + 1, "{kill_after}");
    // Readiness follows the service that acts from memory while etcd is away.
    assert!(deployment.contains("service: firl.v1.Acting"));
}

#[test]
fn the_systemd_cluster_files_agree_with_each_other() {
    let cluster = include_str!("../../deploy/cluster/cluster.toml");
    let members = [
        include_str!("../../deploy/cluster/etcd-m1.env"),
        include_str!("../../deploy/cluster/etcd-m2.env"),
        include_str!("../../deploy/cluster/etcd-m3.env"),
    ];
    let cfg = ServeConfig::from_toml(cluster).unwrap();
    cfg.validate().unwrap();
    let var = |env: &'static str, name: &str| -> &'static str {
        env.lines()
            .find_map(|l| l.strip_prefix(&format!("{name}=")))
            .unwrap_or_else(|| panic!("{name}"))
    };
    // The replicas reach every member where it advertises itself.
    let advertised: Vec<String> = members
        .iter()
        .map(|m| var(m, "ETCD_ADVERTISE_CLIENT_URLS").to_string())
        .collect();
    assert_eq!(cfg.etcd.unwrap().endpoints, advertised);
    // One initial cluster, naming each member at its peer address.
    let initial = var(members[0], "ETCD_INITIAL_CLUSTER");
    for m in members {
        assert_eq!(var(m, "ETCD_INITIAL_CLUSTER"), initial);
        let me = format!(
            "{}={}",
            var(m, "ETCD_NAME"),
            var(m, "ETCD_INITIAL_ADVERTISE_PEER_URLS")
        );
        assert!(initial.split(',').any(|e| e == me), "{me} not in {initial}");
        // firl's default request limits are the ones these members run with.
        let limits = firl::store::etcd::EtcdLimits::default();
        assert_eq!(
            var(m, "ETCD_MAX_REQUEST_BYTES"),
            limits.max_request_bytes.to_string()
        );
        assert_eq!(var(m, "ETCD_MAX_TXN_OPS"), limits.max_txn_ops.to_string());
    }
    let unit = include_str!("../../deploy/cluster/firl-replica@.service");
    let stop: u64 = unit
        .lines()
        .find_map(|l| l.strip_prefix("TimeoutStopSec="))
        .expect("TimeoutStopSec")
        .parse()
        .unwrap();
    assert!(stop > ServeConfig::default().shutdown_grace_seconds + 1);
}
