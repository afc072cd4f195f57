//! `firl admin rotate-session-key --store`: a rotation of a shared library's session keys
//! reaches every replica while they serve, and unary episodes in flight go on across it, on
//! either replica.

use super::ops::teach;
use super::service::{config, connect};
use firl::api::v1 as pb;
use firl::client::{Client, observation};
use firl::env::{Color, TaskSpec};
use firl::server::{ServeConfig, start};
use std::time::{Duration, Instant};

fn replica(dir: &std::path::Path, etcd: &firl::store::etcd::EtcdOptions) -> ServeConfig {
    ServeConfig {
        etcd: Some(etcd.clone()),
        ..config(dir)
    }
}

/// A unary Act step of the episode with seed `seed`, continuing `previous` when given.
fn step(seed: u64, previous: Option<&pb::ActResponse>) -> pb::ActRequest {
    pb::ActRequest {
        task: "doors".into(),
        observation: Some(observation(
            &TaskSpec::open_doors(vec![Color::Red, Color::Blue]).generate(seed),
        )),
        session_state: previous.map_or(Vec::new(), |p| p.session_state.clone()),
        executed_action: previous.map(|p| p.action),
        ..Default::default()
    }
}

/// The id of the key a state was sealed with (its layout: docs/sessions.md).
fn key_of(reply: &pb::ActResponse) -> u32 {
    u32::from_be_bytes(reply.session_state[1..5].try_into().unwrap())
}

async fn rotate(url: &str) -> String {
    let args = ["admin", "rotate-session-key", "--store", url].map(String::from);
    let out = super::bin::output_async(args.to_vec()).await;
    assert!(out.status.success(), "{out:?}");
    String::from_utf8(out.stdout).unwrap()
}

/// Waits (at most 10 s) until a new episode on `client` is sealed with key `id`.
async fn seals_with(client: &mut Client, id: u32) {
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let fresh = client.acting.act(step(5, None)).await.unwrap().into_inner();
        if key_of(&fresh) == id {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "still sealing with key {}",
            key_of(&fresh)
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_rotation_reaches_every_replica_and_episodes_in_flight_go_on() {
    let etcd = super::etcd::fresh_library();
    let url = format!(
        "etcd://{}/{}",
        etcd.endpoints[0].trim_start_matches("http://"),
        etcd.prefix
    );
    let (dir_a, dir_b) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
    let a = start(&replica(dir_a.path(), &etcd)).await.unwrap();
    let b = start(&replica(dir_b.path(), &etcd)).await.unwrap();
    let (mut ca, mut cb) = (connect(a.addr).await, connect(b.addr).await);
    teach(&mut ca, "doors").await;
    let first = cb.acting.act(step(1, None)).await.unwrap().into_inner();
    assert_eq!(key_of(&first), 1);

    let out = rotate(&url).await;
    println!("{out}");
    assert!(
        out.contains("key 2 is current; states sealed with key 1 still open"),
        "{out}"
    );
    seals_with(&mut ca, 2).await;
    seals_with(&mut cb, 2).await;
    // The episode B sealed with key 1 goes on on A, which seals its next state with key 2,
    // and B opens that one.
    let second = ca
        .acting
        .act(step(1, Some(&first)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(key_of(&second), 2);
    let third = cb
        .acting
        .act(step(1, Some(&second)))
        .await
        .unwrap()
        .into_inner();
    assert_eq!(key_of(&third), 2);

    // A second rotation drops key 1 on both replicas; key 2's states still open.
    assert!(rotate(&url).await.contains("key 3 is current"));
    seals_with(&mut ca, 3).await;
    seals_with(&mut cb, 3).await;
    for client in [&mut ca, &mut cb] {
        let refused = client.acting.act(step(1, Some(&first))).await.unwrap_err();
        assert_eq!(refused.code(), tonic::Code::InvalidArgument, "{refused:?}");
        assert!(
            refused
                .message()
                .contains("session_state: sealed with key 1"),
            "{refused:?}"
        );
        let fourth = client
            .acting
            .act(step(1, Some(&third)))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(key_of(&fourth), 3);
    }
    a.stop().await.unwrap();
    b.stop().await.unwrap();
}
