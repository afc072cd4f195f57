//! The etcd store at its limits: a blob past `max_blob_bytes` and a write past etcd's quota
//! are refused with RESOURCE_EXHAUSTED and leave nothing behind; a value past etcd's request
//! size is kept as a blob and reads back as it was written.

use super::bin::ServerProcess;
use super::etcd::{Backend, Place, cluster_with, task_record};
use super::service::{connect, safetensors_of};
use firl::api::v1 as pb;
use firl::server::start;

/// A box skill of two hidden layers, `wide` then `narrow` wide (its weights about
/// 4·wide·narrow bytes).
fn wide_skill(name: &str, wide: usize, narrow: usize) -> (pb::SkillManifest, Vec<u8>) {
    let w =
        |n: usize, m: usize| -> Vec<f32> { (0..n * m).map(|i| (i % 7) as f32 * 0.01).collect() };
    let (w0, w1, w2) = (w(wide, 4), w(narrow, wide), w(2, narrow));
    let (b0, b1, b2) = (vec![0.0f32; wide], vec![0.0f32; narrow], vec![0.0f32; 2]);
    let bytes = safetensors_of(vec![
        ("0.weight".into(), vec![wide, 4], &w0),
        ("0.bias".into(), vec![wide], &b0),
        ("2.weight".into(), vec![narrow, wide], &w1),
        ("2.bias".into(), vec![narrow], &b1),
        ("4.weight".into(), vec![2, narrow], &w2),
        ("4.bias".into(), vec![2], &b2),
    ]);
    let (mut manifest, _) = super::trust::tiny_skill(name, 1);
    manifest.network = Some(pb::NetworkConfig {
        sizes: vec![4, wide as u32, narrow as u32, 2],
        activation: "tanh".into(),
    });
    manifest.weights_sha256 = firl::policy::skill::sha256_hex(&bytes);
    (manifest, bytes)
}

async fn names(client: &mut firl::client::Client) -> Vec<String> {
    client
        .skills
        .list_skills(pb::ListSkillsRequest::default())
        .await
        .unwrap()
        .into_inner()
        .skills
        .into_iter()
        .map(|s| s.name)
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_blob_past_max_blob_bytes_is_refused_and_nothing_is_stored() {
    let mut place = Place::new(Backend::Etcd);
    place.etcd.as_mut().unwrap().limits.max_blob_bytes = 1024 * 1024;
    let server = start(&place.serve_config_no_seed()).await.unwrap();
    let mut client = connect(server.addr).await;
    // 2.4 MiB of weights, 0.24 MiB: one refused, one stored in chunks.
    let (manifest, bytes) = wide_skill("big", 1000, 600);
    let err = super::service::put_skill(&mut client, manifest, &bytes)
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::ResourceExhausted, "{err:?}");
    assert!(
        err.message().contains("max_blob_bytes"),
        "{}",
        err.message()
    );
    let (manifest, bytes) = wide_skill("fits", 500, 100);
    super::service::put_skill(&mut client, manifest, &bytes)
        .await
        .unwrap();
    assert_eq!(names(&mut client).await, ["fits"]);
    server.stop().await.unwrap();
    let store = place.open().unwrap();
    assert_eq!(store.blobs.list().unwrap().len(), 1);
    let report = firl::service::verify::verify(&store).unwrap();
    assert!(report.problems.is_empty(), "{report}");
    assert!(
        report.unfinished.is_empty(),
        "refused before a chunk: {report}"
    );
}

/// A blob write cut short leaves chunks without a manifest: verify lists them (they only take
/// space; nothing reads them) and finds no problem.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn verify_lists_chunks_a_cut_short_write_left() {
    let place = Place::new(Backend::Etcd);
    let store = place.open().unwrap();
    let kept = store.blobs.put(b"a whole blob").unwrap();
    let options = place.etcd.as_ref().unwrap();
    let mut etcd = etcd_client::Client::connect(options.endpoints.clone(), None)
        .await
        .unwrap();
    let digest = firl::policy::skill::sha256_hex(b"never finished");
    for chunk in 0..2 {
        let key = format!("{}/chunks/{digest}/{chunk:08x}", options.prefix);
        etcd.put(key, b"half".to_vec(), None).await.unwrap();
    }
    let report = tokio::task::spawn_blocking(move || firl::service::verify::verify(&store))
        .await
        .unwrap()
        .unwrap();
    println!("{report}");
    assert!(report.problems.is_empty(), "{report}");
    assert_eq!(
        report.unfinished,
        [format!("{digest}: 2 chunk(s) and no manifest")],
        "{report} (kept: {kept})"
    );
    assert!(
        report.to_string().contains("1 unfinished blob write(s)"),
        "{report}"
    );
}

/// The server is a child process: the test binary's memory (other tests measure it) stays
/// out of these uploads.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn past_etcds_quota_writes_are_refused_reads_go_on_and_nothing_is_half_written() {
    // etcd's smallest useful quota: a few MiB of uploads fill it.
    let members = cluster_with(1, &["--quota-backend-bytes", "16777216"]);
    let url = firl::bench::local_cluster::store_url(&members, "quota");
    let dir = tempfile::tempdir().unwrap();
    let server = ServerProcess::start_with(dir.path(), &["--store", &url, "--no-seed"]);
    let mut client = connect(server.addr.parse().unwrap()).await;
    let mut stored = Vec::new();
    let mut refused = None;
    for i in 0..40 {
        // 2.4 MiB each, distinct content.
        let (mut manifest, mut bytes) = wide_skill(&format!("s{i}"), 1000, 600);
        // The last bias differs (little-endian f32: its high byte), so each is its own blob.
        let n = bytes.len();
        bytes[n - 1] = 0x3c;
        bytes[n - 2] = i as u8;
        manifest.weights_sha256 = firl::policy::skill::sha256_hex(&bytes);
        match super::service::put_skill(&mut client, manifest, &bytes).await {
            Ok(_) => stored.push(format!("s{i}")),
            Err(e) => {
                refused = Some(e);
                break;
            }
        }
    }
    let err = refused.expect("the quota refused a write");
    assert_eq!(err.code(), tonic::Code::ResourceExhausted, "{err:?}");
    assert!(
        err.message().contains("etcd's database is full"),
        "{}",
        err.message()
    );
    println!(
        "quota 16 MiB: {} skills of 2.4 MiB stored, the next refused: {}",
        stored.len(),
        err.message()
    );
    // Reads go on, and the refused skill left no record.
    stored.sort();
    let mut listed = names(&mut client).await;
    listed.sort();
    assert_eq!(listed, stored);
    // The admin commands open the full etcd (a replica's open takes a lease, a write it
    // refuses), and verify finds it clean.
    let options = firl::store::etcd::EtcdOptions::from_url(&url).unwrap();
    let scratch = tempfile::tempdir().unwrap();
    assert!(firl::store::Store::open_etcd_existing(scratch.path(), &options).is_err());
    let store = firl::store::Store::open_etcd_to_inspect(scratch.path(), &options).unwrap();
    let verified = super::bin::output_async(
        ["admin", "verify", "--store", &url]
            .map(String::from)
            .to_vec(),
    )
    .await;
    let text = String::from_utf8_lossy(&verified.stdout);
    assert!(verified.status.success(), "{verified:?}");
    assert!(text.contains("no problems found"), "{text}");
    // The refused upload's chunks written before the quota answered (if any) are the only
    // unfinished write verify lists: every stored blob has its manifest. (Its digest is the
    // stored weights', which the server encodes itself, so it is not compared.)
    let unfinished = store.blobs.unfinished().unwrap();
    println!("unfinished after the refusal: {unfinished:?}");
    assert!(unfinished.len() <= 1, "{unfinished:?}");
    assert!(
        unfinished
            .iter()
            .all(|u| u.ends_with("chunk(s) and no manifest")),
        "{unfinished:?}"
    );
}

#[test]
fn a_value_past_etcds_request_size_is_kept_as_a_blob_and_reads_back() {
    let place = Place::new(Backend::Etcd);
    let store = place.open().unwrap();
    let task = task_record("long", "x".repeat(700_000), Vec::new());
    assert!(store.insert_task(&task).unwrap());
    store.put_task(&task).unwrap();
    assert_eq!(store.task("long").unwrap().unwrap(), task);
    assert_eq!(store.tasks().unwrap(), vec![task.clone()]);
    // Kept as one blob, the record's own bytes.
    let blobs = store.blobs.list().unwrap();
    assert_eq!(blobs.len(), 1);
    let (_, bytes) = store.tree_entries("tasks").unwrap().remove(0);
    assert_eq!(firl::policy::skill::sha256_hex(&bytes), blobs[0]);
}

/// A page of a scan holds up to 64 inline values of up to 512 KiB: more than tonic's default
/// 4 MiB reply limit, which the store raises (before, such a list failed to decode).
#[test]
fn a_scan_page_of_large_inline_values_reads_back() {
    let place = Place::new(Backend::Etcd);
    let store = place.open().unwrap();
    let mut written = Vec::new();
    for i in 0..12 {
        let task = task_record(&format!("long-{i:02}"), "x".repeat(400_000), Vec::new());
        assert!(store.insert_task(&task).unwrap());
        written.push(task);
    }
    // Inline (each under 512 KiB), so no blob holds them.
    assert!(store.blobs.list().unwrap().is_empty());
    assert_eq!(store.tasks().unwrap(), written);
}
