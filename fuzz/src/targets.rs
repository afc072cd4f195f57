//! What each fuzz target does with its input: hand the bytes to a decoder of untrusted data
//! and use what decodes the way firl then uses it. Bad input must end in an error, never a
//! panic. Shared by the cargo-fuzz targets (fuzz/fuzz_targets/) and by the corpus replay in
//! the main test suite (tests/it/decoders.rs), so this file names only `firl` and serde_json.

use firl::policy::skill::{weights_from_safetensors, weights_from_torch_sequential};
use firl::policy::{Skill, SkillMeta, SkillPackage};

/// Uploaded weights in each accepted format: firl's safetensors, a PyTorch `nn.Sequential`
/// state dict and a Stable-Baselines3 policy state dict.
pub fn weights(data: &[u8]) {
    let _ = weights_from_safetensors(data);
    let _ = weights_from_torch_sequential(data);
    let _ = firl::policy::sb3::weights_from_sb3(data);
}

/// A demonstrations file (`firl fit --demos`, `firl demo upload`) of every world: the grid
/// world's, whose layouts are then built into episodes, the buttons and the valves world's.
pub fn demo_file(data: &[u8]) {
    use firl::demo::DemoFile;
    use firl::world::{Buttons, Grid, Valves};
    if let Ok(file) = DemoFile::<Grid>::parse(data, "fuzz input") {
        for demo in &file.demonstrations {
            if let Ok(episode) = firl::env::Episode::from_layout(&demo.start.layout) {
                let _ = episode.observe();
            }
        }
    }
    let _ = DemoFile::<Buttons>::parse(data, "fuzz input");
    let _ = DemoFile::<Valves>::parse(data, "fuzz input");
}

/// Splits `data` into `n` parts at the first `n - 1` occurrences of `\n--\n` (the corpus
/// files of multi-file inputs are written that way).
fn parts(data: &[u8], n: usize) -> Vec<&[u8]> {
    const SEP: &[u8] = b"\n--\n";
    let mut out = Vec::with_capacity(n);
    let mut rest = data;
    while out.len() + 1 < n {
        match rest.windows(SEP.len()).position(|w| w == SEP) {
            Some(at) => {
                out.push(&rest[..at]);
                rest = &rest[at + SEP.len()..];
            }
            None => break,
        }
    }
    out.push(rest);
    out.resize(n, &[]);
    out
}

/// A skill package's three files (`skill.json`, `network.json`, `weights.safetensors`,
/// separated by `\n--\n`): `SkillPackage::from_files`, and, since a fuzzer cannot forge the
/// checksum, the same package with the checksum taken as right, validated, loaded as a
/// network and run once.
pub fn skill_package(data: &[u8]) {
    let p = parts(data, 3);
    let (meta, network, bytes) = (p[0], p[1], p[2]);
    let _ = SkillPackage::from_files(meta, network, bytes);
    let (Ok(meta), Ok(network), Ok(weights)) = (
        serde_json::from_slice::<SkillMeta>(meta),
        serde_json::from_slice(network),
        weights_from_safetensors(bytes),
    ) else {
        return;
    };
    let package = SkillPackage {
        meta,
        network,
        weights,
    };
    if package.validate().is_err() {
        return;
    }
    let inputs = package.network.sizes[0];
    if let Ok(skill) = Skill::new(package) {
        let _ = skill.forward(&vec![0.5; inputs], 1);
    }
}

/// A stored record as the store reads it back, through its versioned decoder (`v` first,
/// then that version's frozen type, then the service's record): the first byte picks the
/// record kind, the rest is the stored value. Kind 6 is a blob of demonstration steps.
pub fn records(data: &[u8]) {
    use firl::records::*;
    use firl::store::records::{decode, decode_demo_steps};
    let Some((&kind, json)) = data.split_first() else {
        return;
    };
    let key = b"fuzz\0\0\0\0\x01";
    match kind % 7 {
        0 => drop(decode::<SkillHead>(key, json)),
        1 => {
            if let Ok(r) = decode::<SkillVersionRecord>(key, json) {
                // What acting and pool checks derive from a stored version.
                let _ = r.observation.validate();
                let _ = r.observation.layout();
                let _ = r.action.validate();
                let _ = r.network.validate();
            }
        }
        2 => drop(decode::<TaskRecord>(key, json)),
        3 => drop(decode::<DemoRecord>(key, json)),
        // Decoding converts the layers to the network's weights.
        4 => drop(decode::<ControllerRecord>(key, json)),
        5 => drop(decode::<JobRecord>(key, json)),
        // The committed corpus keeps its kinds: 6 feeds the steps and the outcome decoders.
        _ => {
            drop(decode_demo_steps(json));
            drop(decode::<OutcomeRecord>(key, json));
        }
    }
}
