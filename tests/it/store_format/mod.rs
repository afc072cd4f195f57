//! The store's frozen record types read and write exactly what f07b41b's store did: every
//! line of tests/fixtures/store/ (written by scripts/store_fixtures/ with that commit's code,
//! one record of every kind and every variant of what they carry) decodes to the values it
//! was written from and encodes back to the same bytes; an unknown format version is refused
//! by name; a database of such records opens and reads back through the typed operations.

pub mod samples;

use super::etcd::{Backend, Place};
use firl::store::backend::Tree;
use firl::store::raw::RawDb;
use firl::store::records::{decode, decode_demo_steps, encode, encode_demo_steps};
use firl::store::{Kind, Record, migrate};
use std::fmt::Debug;
use std::path::Path;

fn fixture_lines(file: &str) -> Vec<Vec<u8>> {
    let path = Path::new("tests/fixtures/store").join(file);
    let text = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.split(|&b| b == b'\n')
        .filter(|l| !l.is_empty())
        .map(<[u8]>::to_vec)
        .collect()
}

/// Each line of `file` decodes to `expected`'s record and re-encodes byte for byte.
fn round_trip<T: Record + PartialEq + Debug>(file: &str, expected: Vec<T>) -> usize {
    let lines = fixture_lines(file);
    assert_eq!(lines.len(), expected.len(), "{file}: records");
    for (i, (line, want)) in lines.iter().zip(&expected).enumerate() {
        let decoded: T =
            decode(&want.key(), line).unwrap_or_else(|e| panic!("{file} line {}: {e}", i + 1));
        assert_eq!(&decoded, want, "{file} line {}", i + 1);
        let encoded = encode(&decoded);
        assert_eq!(
            String::from_utf8_lossy(&encoded),
            String::from_utf8_lossy(line),
            "{file} line {}: re-encoded",
            i + 1
        );
    }
    lines.len()
}

#[test]
fn every_fixture_record_decodes_to_its_values_and_encodes_to_the_same_bytes() {
    let n = round_trip("skill_heads.jsonl", samples::heads())
        + round_trip("skill_versions.jsonl", samples::versions())
        + round_trip("tasks.jsonl", samples::tasks())
        + round_trip("demos.jsonl", samples::demos())
        + round_trip("controllers.jsonl", samples::controllers())
        + round_trip("jobs.jsonl", samples::jobs());
    let blob = &fixture_lines("demo_steps.jsonl")[0];
    assert_eq!(decode_demo_steps(blob).unwrap(), samples::steps());
    assert_eq!(encode_demo_steps(&samples::steps()).unwrap(), *blob);
    println!(
        "{} records and 1 steps blob: decoded and re-encoded byte for byte",
        n
    );
}

fn first_line(file: &str) -> String {
    String::from_utf8(fixture_lines(file).remove(0)).unwrap()
}

#[test]
fn an_unknown_format_version_is_refused_naming_the_kind_the_key_and_the_version() {
    let task = first_line("tasks.jsonl").replacen("{\"v\":1,", "{\"v\":7,", 1);
    let err = decode::<firl::records::TaskRecord>(b"minimal", task.as_bytes())
        .unwrap_err()
        .to_string();
    assert_eq!(
        err,
        "task minimal: format v7 is unknown to this firl binary, which reads v1"
    );
    let version = first_line("skill_versions.jsonl").replacen("{\"v\":1,", "{\"v\":3,", 1);
    let key = firl::store::keys::numbered("open-red", 1);
    let err = decode::<firl::records::SkillVersionRecord>(&key, version.as_bytes())
        .unwrap_err()
        .to_string();
    assert_eq!(
        err,
        "skill version open-red/1: format v3 is unknown to this firl binary, which reads v1 and v2"
    );
    // Migration 2's marker on the versions it rewrote reads as the same shape.
    let migrated = first_line("skill_versions.jsonl").replacen("{\"v\":1,", "{\"v\":2,", 1);
    let record: firl::records::SkillVersionRecord = decode(&key, migrated.as_bytes()).unwrap();
    assert_eq!(record, samples::versions()[0]);
    let job = first_line("jobs.jsonl").replacen("\"v\":1,", "", 1);
    let err = decode::<firl::records::JobRecord>(&firl::store::keys::job(1), job.as_bytes())
        .unwrap_err()
        .to_string();
    assert!(
        err.starts_with("job 1: does not decode: missing field `v`"),
        "{err}"
    );
}

#[test]
fn a_bad_inline_step_is_named_by_its_index() {
    let demo = first_line("demos.jsonl").replacen("\"obs\":[0,3,", "\"obs\":[3,", 1);
    let key = firl::store::keys::demo("minimal", 1);
    let err = decode::<firl::records::DemoRecord>(&key, demo.as_bytes())
        .unwrap_err()
        .to_string();
    assert_eq!(
        err,
        "demonstration minimal/1: does not decode: steps[0].obs: 146 values, a MiniGrid image has 147"
    );
}

/// Stores a value under a key of a kind's tree, as bytes, past the typed operations.
type RawInsert<'a> = &'a dyn Fn(Kind, &[u8], &[u8]);

/// Writes every line of `file` under its record's key.
fn insert_lines<T: Record>(insert: RawInsert, file: &str, records: &[T]) {
    for (line, record) in fixture_lines(file).iter().zip(records) {
        insert(T::KIND, &record.key(), line);
    }
}

/// Every fixture record stored as its bytes.
fn insert_fixtures(insert: RawInsert) {
    insert_lines(insert, "skill_heads.jsonl", &samples::heads());
    insert_lines(insert, "skill_versions.jsonl", &samples::versions());
    insert_lines(insert, "tasks.jsonl", &samples::tasks());
    insert_lines(insert, "demos.jsonl", &samples::demos());
    insert_lines(insert, "controllers.jsonl", &samples::controllers());
    insert_lines(insert, "jobs.jsonl", &samples::jobs());
}

#[test]
fn a_sled_database_of_f07b41b_records_opens_and_reads_back_through_the_typed_operations() {
    let place = Place::new(Backend::Sled);
    {
        let db = RawDb::create_at_version(place.dir.path(), migrate::SCHEMA_VERSION).unwrap();
        insert_fixtures(&|kind, key, value| db.insert(kind, key, value).unwrap());
        db.flush().unwrap();
    }
    reads_back_through_the_typed_operations(&place);
}

#[test]
fn an_etcd_library_of_f07b41b_records_opens_and_reads_back_through_the_typed_operations() {
    let place = Place::new(Backend::Etcd);
    drop(place.open().unwrap());
    let raw = firl::store::etcd::EtcdBackend::connect(place.etcd.as_ref().unwrap()).unwrap();
    insert_fixtures(&|kind, key, value| raw.insert(Tree::of(kind), key, value.to_vec()).unwrap());
    reads_back_through_the_typed_operations(&place);
}

fn reads_back_through_the_typed_operations(place: &Place) {
    let store = place.open().unwrap();
    assert_eq!(
        store.skill_head("open-red").unwrap(),
        Some(samples::heads()[0].clone())
    );
    assert_eq!(
        store.skill_versions("open-blue").unwrap(),
        vec![samples::versions()[1].clone()]
    );
    let mut tasks = samples::tasks();
    tasks.sort_by(|a, b| a.name.cmp(&b.name));
    assert_eq!(store.tasks().unwrap(), tasks);
    assert_eq!(
        store.demos("full").unwrap(),
        vec![samples::demos()[1].clone()]
    );
    assert_eq!(
        store.demo_steps(&samples::demos()[0]).unwrap(),
        samples::steps()
    );
    assert_eq!(
        store.controller("automatic", 2).unwrap(),
        Some(samples::controllers()[2].clone())
    );
    assert_eq!(store.latest_controller_version("full").unwrap(), 1);
    assert_eq!(store.jobs().unwrap(), samples::jobs());
    // `firl admin verify` decodes every record; what it finds is only what the fixtures
    // point to and do not hold (weights and steps blobs, a skill's version 4,000,000,000).
    let report = firl::service::verify::verify(&store).unwrap();
    assert_eq!(
        report.records,
        vec![
            ("skill", 2),
            ("skill version", 5),
            ("task", 5),
            ("demonstration", 2),
            ("controller", 3),
            ("job", 5),
            // The f07b41b database predates outcomes: the migration creates the tree empty.
            ("outcome", 0),
        ]
    );
    let decoding: Vec<_> = report
        .problems
        .iter()
        .filter(|p| p.problem.contains("decode"))
        .collect();
    assert!(decoding.is_empty(), "{decoding:?}");
    assert_eq!(report.problems.len(), 7, "{report}");

    // Rewritten through the typed operations, every record is stored as the same bytes.
    for task in store.tasks().unwrap() {
        store.put_task(&task).unwrap();
    }
    for demo in samples::demos() {
        store.put_demo(&demo).unwrap();
    }
    // Controller versions are never rewritten (their bytes are checked by the encoding test).
    for c in samples::controllers() {
        let refused = store.put_controller(&c).unwrap_err();
        assert!(refused.to_string().contains("exists already"), "{refused}");
    }
    for job in store.jobs().unwrap() {
        store.put_job(&job).unwrap();
    }
    // Already deprecated: deprecating again rewrites it unchanged.
    store.deprecate_skill_version("open-blue", 2).unwrap();
    drop(store);
    let store = place.open().unwrap();
    for (kind, file) in [
        (Kind::SkillHead, "skill_heads.jsonl"),
        (Kind::SkillVersion, "skill_versions.jsonl"),
        (Kind::Task, "tasks.jsonl"),
        (Kind::Demo, "demos.jsonl"),
        (Kind::Controller, "controllers.jsonl"),
        (Kind::Job, "jobs.jsonl"),
    ] {
        let mut stored: Vec<Vec<u8>> = store
            .tree_entries(kind.tree())
            .unwrap()
            .into_iter()
            .map(|(_, v)| v)
            .collect();
        let mut lines = fixture_lines(file);
        stored.sort();
        lines.sort();
        assert!(stored == lines, "{file}: the stored bytes changed");
    }
}

/// A clamp bound, added to v1 skill versions after they shipped: a version without one (every
/// fixture line) is stored as before, byte for byte (above); one with a bound writes it last
/// in its observation and reads it back.
#[test]
fn a_skill_versions_clip_is_stored_only_when_it_has_one() {
    let mut record = samples::versions()
        .into_iter()
        .find(|v| v.observation.kind == firl::policy::ObservationKind::Box)
        .expect("a box version among the samples");
    assert_eq!(record.observation.clip, None);
    let plain = String::from_utf8(encode(&record)).unwrap();
    assert!(!plain.contains("clip"), "{plain}");
    record.observation.clip = Some(10.0);
    let clipped = String::from_utf8(encode(&record)).unwrap();
    let offset = record
        .observation
        .offset
        .iter()
        .map(|v| format!("{v:?}"))
        .collect::<Vec<_>>()
        .join(",");
    assert!(
        clipped.contains(&format!("\"offset\":[{offset}],\"clip\":10.0}}")),
        "{clipped}"
    );
    assert_eq!(
        decode::<firl::records::SkillVersionRecord>(&record.key(), clipped.as_bytes()).unwrap(),
        record
    );
}
