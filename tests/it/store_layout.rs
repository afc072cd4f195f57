//! The database's key layout, pinned: every tree's keys (and the blobs' names) after a fixed
//! sequence of calls through the real server, against `tests/fixtures/store/key_layout.txt`.
//! The record bytes are pinned by `store_format`; this pins where they live, so a change of
//! the storage backend under the typed operations cannot move a key unnoticed. Regenerate
//! the file (only for a deliberate change of layout, said in the commit) with
//! `FIRL_WRITE_KEY_LAYOUT=1 cargo test --test firl store_layout`.

use super::etcd::{Backend, Place};
use super::float_fields::fitted_task_on;
use super::service::put_skill;
use super::trust::tiny_skill;
use firl::api::v1 as pb;
use firl::store::Store;
use std::fmt::Write as _;
use std::path::Path;

/// A key as text: printable ASCII as it is, every other byte as `\xNN`.
fn shown(key: &[u8]) -> String {
    key.iter()
        .map(|&b| {
            if b.is_ascii_graphic() && b != b'\\' {
                (b as char).to_string()
            } else {
                format!("\\x{b:02x}")
            }
        })
        .collect()
}

fn layout(store: &Store) -> String {
    let mut out = String::new();
    for tree in store.tree_names() {
        let entries = store.tree_entries(&tree).unwrap();
        writeln!(out, "[{tree}] {} keys", entries.len()).unwrap();
        for (key, _) in entries {
            writeln!(out, "  {}", shown(&key)).unwrap();
        }
    }
    let mut blobs = store.blobs.list().unwrap();
    blobs.sort();
    writeln!(out, "[blobs] {}", blobs.len()).unwrap();
    for b in blobs {
        writeln!(out, "  {b}").unwrap();
    }
    out
}

/// The layout etcd holds for the fixture's sled layout: the same trees and keys but for what
/// only sled has (its default tree, the acknowledged-writes count the witness checks) and
/// the session keys, a file beside sled's database.
fn on_etcd(sled: &str) -> String {
    let mut out = String::new();
    for line in sled.lines() {
        match line {
            "[__sled__default] 0 keys" | "  acknowledged_writes" => {}
            // Replicas share their session keys through the library.
            "  schema_version" => out.push_str("  schema_version\n  session_keys\n"),
            l => {
                out.push_str(l);
                out.push('\n');
            }
        }
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_trees_keys_stay_where_they_are_on_sled() {
    keys_stay_where_they_are(Backend::Sled).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_trees_keys_stay_where_they_are_on_etcd() {
    keys_stay_where_they_are(Backend::Etcd).await;
}

async fn keys_stay_where_they_are(backend: Backend) {
    let place = Place::new(backend);
    // Skill `s` v1, task `t`, one demonstration, fit job 1 → controller 1.
    let (server, mut client) = fitted_task_on(place.serve_config()).await;
    // A second version of `s`, deprecated; a second skill.
    let (manifest, bytes) = tiny_skill("s", 2);
    put_skill(&mut client, manifest, &bytes).await.unwrap();
    client
        .skills
        .deprecate_skill_version(pb::DeprecateSkillVersionRequest {
            name: "s".into(),
            version: 2,
        })
        .await
        .unwrap();
    let (manifest, bytes) = tiny_skill("u", 3);
    put_skill(&mut client, manifest, &bytes).await.unwrap();
    // Two episodes counted for controller 1, one of them reported twice.
    for id in ["ep-a", "ep-b", "ep-a"] {
        client
            .acting
            .report_episode(pb::ReportEpisodeRequest {
                task: "t".into(),
                controller_version: 1,
                episode: Some(pb::EpisodeEnd {
                    episode_id: id.into(),
                    success: true,
                    total_return: 1.0,
                    steps: 14,
                    ..Default::default()
                }),
            })
            .await
            .unwrap();
    }
    server.stop().await.unwrap();

    let got = layout(&place.open().unwrap());
    let fixture = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/store/key_layout.txt");
    if std::env::var_os("FIRL_WRITE_KEY_LAYOUT").is_some() && matches!(backend, Backend::Sled) {
        std::fs::write(&fixture, &got).unwrap();
    }
    let expected = std::fs::read_to_string(&fixture).unwrap();
    let expected = match backend {
        Backend::Sled => expected,
        Backend::Etcd => on_etcd(&expected),
    };
    assert!(
        got == expected,
        "the key layout moved:\n--- tests/fixtures/store/key_layout.txt\n{expected}\n--- now\n{got}"
    );
}
