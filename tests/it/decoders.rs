//! Issue 13 ("Trust"): every decoder of untrusted bytes on every input of the fuzz corpus
//! (fuzz/corpus/<target>/, the seeds plus any input that once crashed a target): the same
//! target bodies cargo-fuzz runs (fuzz/src/targets.rs), here without libFuzzer, so CI replays
//! the corpus on every run. A panic fails the test and names the file.

#[path = "../../fuzz/src/targets.rs"]
mod targets;

use std::path::Path;

fn replay(target: &str, run: fn(&[u8])) {
    let dir = Path::new("fuzz/corpus").join(target);
    let mut files: Vec<_> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(
        files.len() >= 3,
        "{}: a corpus of {} files",
        dir.display(),
        files.len()
    );
    for f in &files {
        let data = std::fs::read(f).unwrap();
        if std::panic::catch_unwind(|| run(&data)).is_err() {
            panic!("{target}: {} makes the decoder panic", f.display());
        }
    }
    println!("{target}: {} corpus inputs, no panic", files.len());
}

#[test]
fn weights_decoders_survive_the_corpus() {
    replay("weights", targets::weights);
}

#[test]
fn demo_file_decoders_survive_the_corpus() {
    replay("demo_file", targets::demo_file);
}

#[test]
fn skill_package_decoder_survives_the_corpus() {
    replay("skill_package", targets::skill_package);
}

#[test]
fn record_decoders_survive_the_corpus() {
    replay("records", targets::records);
}
