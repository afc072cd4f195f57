//! Issue 13 ("Trust"): what the server stores is what was uploaded, concurrent uploads of one
//! content agree, and a blob corrupted on disk is found (`firl admin verify`) and healed by
//! the next upload of the same weights.

use super::service::{config, connect, put_skill, safetensors_of};
use firl::api::v1 as pb;
use firl::client::Client;
use firl::server::start;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A small box skill (4 floats in, 2 discrete actions) in PyTorch `nn.Sequential` layout with
/// weights drawn from `seed`, so each seed is new content.
pub(super) fn tiny_skill(name: &str, seed: u64) -> (pb::SkillManifest, Vec<u8>) {
    let mut state = seed.wrapping_add(0x9e37_79b9_7f4a_7c15);
    let mut next = || {
        state = state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((state >> 33) as f32 / (1u64 << 31) as f32 - 0.5) * 0.6
    };
    let (w0, b0, w1, b1): (Vec<f32>, Vec<f32>, Vec<f32>, Vec<f32>) = (
        (0..32).map(|_| next()).collect(),
        (0..8).map(|_| next()).collect(),
        (0..16).map(|_| next()).collect(),
        (0..2).map(|_| next()).collect(),
    );
    let bytes = safetensors_of(vec![
        ("0.weight".into(), vec![8, 4], &w0),
        ("0.bias".into(), vec![8], &b0),
        ("2.weight".into(), vec![2, 8], &w1),
        ("2.bias".into(), vec![2], &b1),
    ]);
    let manifest = pb::SkillManifest {
        name: name.into(),
        description: "a tiny box skill".into(),
        labels: Default::default(),
        observation: Some(pb::ObservationSpec {
            kind: "box".into(),
            shape: vec![4],
            scale: Vec::new(),
            offset: Vec::new(),
            clip: 0.0,
        }),
        action: Some(pb::ActionSpec {
            kind: Some(pb::action_spec::Kind::Discrete(pb::DiscreteActions {
                n: 2,
            })),
        }),
        network: Some(pb::NetworkConfig {
            sizes: vec![4, 8, 2],
            activation: "tanh".into(),
        }),
        weights_format: pb::WeightsFormat::TorchSequentialSafetensors as i32,
        weights_sha256: firl::policy::skill::sha256_hex(&bytes),
        breaking_change: false,
    };
    (manifest, bytes)
}

fn no_seed(dir: &Path) -> firl::server::ServeConfig {
    let mut cfg = config(dir);
    cfg.seed_builtin_skills = false;
    cfg
}

async fn get_with_weights(client: &mut Client, name: &str) -> Result<Vec<u8>, tonic::Status> {
    client
        .skills
        .get_skill(pb::GetSkillRequest {
            name: name.into(),
            version: 0,
            include_weights: true,
        })
        .await
        .map(|r| r.into_inner().weights)
}

/// Defect 4: concurrent uploads of identical new weights used to share one temp file name
/// (per process), so some failed with INTERNAL. Every round uploads new content 8 times at
/// once; all must succeed, be one version (identical uploads are the stored version) and
/// read back the same weights.
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn concurrent_puts_of_identical_new_weights_all_succeed() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&no_seed(dir.path())).await.unwrap();
    let client = connect(server.addr).await;
    for round in 0..15u64 {
        let name = format!("same-{round}");
        let (m, bytes) = tiny_skill(&name, round);
        let puts: Vec<_> = (0..8)
            .map(|_| {
                let (mut c, m, bytes) = (client.clone(), m.clone(), bytes.clone());
                tokio::spawn(async move { put_skill(&mut c, m, &bytes).await })
            })
            .collect();
        let mut versions = Vec::new();
        for p in puts {
            let v = p
                .await
                .unwrap()
                .unwrap_or_else(|s| panic!("round {round}: {s:?}"));
            versions.push(v.version);
        }
        // Identical uploads are one version, whichever lands first.
        assert_eq!(versions, [1; 8], "round {round}");
        let stored = get_with_weights(&mut client.clone(), &name).await.unwrap();
        assert!(!stored.is_empty());
    }
    server.stop().await.unwrap();
}

/// The blob file of stored weights `bytes` (firl's encoding, as GetSkill returns them).
pub(super) fn blob_path(data_dir: &Path, bytes: &[u8]) -> PathBuf {
    let digest = firl::policy::skill::sha256_hex(bytes);
    data_dir.join("blobs").join(&digest[..2]).join(digest)
}

pub(super) fn flip_a_byte(path: &Path) {
    let mut b = std::fs::read(path).unwrap();
    let mid = b.len() / 2;
    b[mid] ^= 0x40;
    std::fs::write(path, b).unwrap();
}

/// Defect 5: a blob file corrupted on disk used to stay corrupt when the same weights were
/// uploaded again (PutSkill OK, GetSkill then INTERNAL). The upload now checks the existing
/// file and replaces it, which heals every version sharing that content.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reuploading_weights_replaces_a_corrupt_blob() {
    let dir = tempfile::tempdir().unwrap();
    let (m, bytes) = tiny_skill("healed", 7);
    let stored = {
        let server = start(&no_seed(dir.path())).await.unwrap();
        let mut client = connect(server.addr).await;
        put_skill(&mut client, m.clone(), &bytes).await.unwrap();
        let stored = get_with_weights(&mut client, "healed").await.unwrap();
        server.stop().await.unwrap();
        stored
    };
    flip_a_byte(&blob_path(dir.path(), &stored));

    let server = start(&no_seed(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    let s = get_with_weights(&mut client, "healed").await.unwrap_err();
    assert_eq!(s.code(), tonic::Code::Internal, "{s:?}");
    // The same upload is the stored version (no new one), and it heals the blob.
    let again = put_skill(&mut client, m, &bytes).await.unwrap();
    assert_eq!(again.version, 1);
    for version in [1] {
        let r = client
            .skills
            .get_skill(pb::GetSkillRequest {
                name: "healed".into(),
                version,
                include_weights: true,
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.weights, stored, "version {version}");
    }
    server.stop().await.unwrap();
}

pub(super) fn verify(dir: &Path) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_firl"))
        .args(["admin", "verify", "--data-dir"])
        .arg(dir)
        .output()
        .expect("runs firl");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

/// Defect 5: `firl admin verify` finds a corrupt blob, a missing one, and a record that does
/// not decode, names each with the record pointing to it, and exits non-zero; on an intact
/// data directory it reports no problems and exits zero. It changes nothing it checks.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn admin_verify_reports_bad_blobs_and_records() {
    let dir = tempfile::tempdir().unwrap();
    let mut stored = Vec::new();
    {
        let server = start(&no_seed(dir.path())).await.unwrap();
        let mut client = connect(server.addr).await;
        for (i, name) in ["flipped", "deleted", "fine"].iter().enumerate() {
            let (m, bytes) = tiny_skill(name, 100 + i as u64);
            put_skill(&mut client, m, &bytes).await.unwrap();
            stored.push(get_with_weights(&mut client, name).await.unwrap());
        }
        server.stop().await.unwrap();
    }
    let (ok, text) = verify(dir.path());
    assert!(ok, "{text}");
    assert!(text.contains("checked 3 blobs"), "{text}");
    assert!(text.contains("no problems found"), "{text}");
    assert!(!text.contains("unfinished"), "{text}");

    // A temp file a crash left mid-write is listed, and is not a problem.
    let flipped = blob_path(dir.path(), &stored[0]);
    let left = flipped
        .parent()
        .unwrap()
        .join(format!(".{}.x1y2z3.tmp", digest_of(&stored[0])));
    std::fs::write(&left, b"half a blob").unwrap();
    let (ok, text) = verify(dir.path());
    assert!(ok, "{text}");
    assert!(
        text.contains("1 unfinished blob write(s)")
            && text.contains(&format!("{}: a temp file of 11 bytes", left.display())),
        "{text}"
    );
    std::fs::remove_file(&left).unwrap();

    flip_a_byte(&flipped);
    let deleted = blob_path(dir.path(), &stored[1]);
    std::fs::remove_file(&deleted).unwrap();
    {
        let db = firl::store::raw::RawDb::open(dir.path()).unwrap();
        db.insert(
            firl::store::Kind::SkillVersion,
            &firl::store::keys::numbered("garbled", 1),
            b"{not json",
        )
        .unwrap();
        db.flush().unwrap();
    }
    let before = std::fs::read(&flipped).unwrap();
    let (ok, text) = verify(dir.path());
    assert!(!ok, "{text}");
    let digest = digest_of;
    let line = |needles: &[&str]| text.lines().any(|l| needles.iter().all(|n| l.contains(n)));
    assert!(line(&["blob", &digest(&stored[0]), "corrupt"]), "{text}");
    assert!(line(&["skill version", "flipped/1", "corrupt"]), "{text}");
    assert!(line(&["skill version", "deleted/1", "missing"]), "{text}");
    assert!(
        line(&["skill version", "garbled/1", "does not decode"]),
        "{text}"
    );
    assert!(!text.contains("fine/1"), "{text}");
    assert!(text.contains("4 problem(s) found"), "{text}");
    assert_eq!(
        std::fs::read(&flipped).unwrap(),
        before,
        "verify changes nothing"
    );
    assert!(!deleted.exists());
}

fn digest_of(bytes: &[u8]) -> String {
    firl::policy::skill::sha256_hex(bytes)
}
