//! The service's domain layer on a real database (sled in a temp dir, and etcd on loopback):
//! migrations, skills, tasks, demonstrations, a fit, acting, and a restart that finds
//! everything again.

use super::etcd::{Backend, Place};
use firl::demo::record_with_instructor;
use firl::env::{Color, TaskSpec};
use firl::learn::firl::{FirlOptions, InputChoice};
use firl::policy::{Observation, SkillPackage};
use firl::records::{SkillRefRecord, TaskRecord, now_ms};
use firl::service::{ActInput, NewSkill, RawStep};
use firl::service::{FitOutcome, Library, Limits, ServiceError};
use firl::store::raw::RawDb;
use firl::store::{Kind, Store, keys, migrate};

fn block<F: std::future::Future>(f: F) -> F::Output {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
        .block_on(f)
}

fn new_skill(color: Color) -> NewSkill {
    let package = SkillPackage::load(&std::path::Path::new("skills").join(color.name())).unwrap();
    NewSkill {
        name: package.meta.name.clone(),
        description: package.meta.description.clone(),
        labels: [("world".to_string(), "opendoors".to_string())].into(),
        observation: package.meta.observation,
        action: package.meta.action,
        network: package.network,
        weights: package.weights,
        breaking_change: false,
    }
}

#[test]
fn migrates_a_schema_1_database_with_inline_weights() {
    let dir = tempfile::tempdir().unwrap();
    {
        let db = RawDb::create_at_version(dir.path(), 1).unwrap();
        // A schema-1 record: weights inline.
        let record =
            serde_json::json!({"v": 1, "name": "s", "version": 1, "weights_inline": [1, 2, 3]});
        db.insert(
            Kind::SkillVersion,
            b"s\0\0\0\0\x01",
            &serde_json::to_vec(&record).unwrap(),
        )
        .unwrap();
        db.flush().unwrap();
    }
    let store = Store::open(dir.path()).unwrap();
    assert_eq!(store.schema_version().unwrap(), migrate::SCHEMA_VERSION);
    drop(store);
    // The migrated record as it is stored (it holds only what the schema-1 record held).
    let db = RawDb::open(dir.path()).unwrap();
    let key = keys::numbered("s", 1);
    let migrated: serde_json::Value =
        serde_json::from_slice(&db.get(Kind::SkillVersion, &key).unwrap().unwrap()).unwrap();
    assert!(migrated.get("weights_inline").is_none());
    let digest = migrated["weights_sha256"].as_str().unwrap();
    assert_eq!(db.blobs.get(digest).unwrap(), vec![1, 2, 3]);
    assert_eq!(migrated["weights_bytes"], 3);
}

#[test]
fn refuses_a_database_newer_than_the_binary() {
    let dir = tempfile::tempdir().unwrap();
    {
        let db = RawDb::open(dir.path()).unwrap();
        db.set_schema_version(99).unwrap();
    }
    let err = Store::open(dir.path()).err().expect("refused");
    assert!(format!("{err:#}").contains("schema version 99"), "{err:#}");
}

#[test]
fn an_etcd_prefix_with_foreign_keys_or_a_newer_schema_is_refused() {
    let place = Place::new(Backend::Etcd);
    let options = place.etcd.clone().unwrap();
    {
        let store = place.open().unwrap();
        assert_eq!(store.schema_version().unwrap(), migrate::SCHEMA_VERSION);
        assert!(store.is_shared());
    }
    // The same prefix opened again is the same library.
    assert_eq!(
        place.open().unwrap().schema_version().unwrap(),
        migrate::SCHEMA_VERSION
    );
    let mut foreign = options.clone();
    foreign.prefix = format!("{}-foreign", options.prefix);
    let raw = firl::store::etcd::EtcdBackend::connect(&foreign).unwrap();
    raw.insert(
        firl::store::backend::Tree::Tasks,
        b"x",
        b"not firl".to_vec(),
    )
    .unwrap();
    let err = Store::open_etcd(place.dir.path(), &foreign)
        .err()
        .expect("refused");
    assert!(format!("{err:#}").contains("not a firl library"), "{err:#}");
    let mut newer = options.clone();
    newer.prefix = format!("{}-newer", options.prefix);
    let raw = firl::store::etcd::EtcdBackend::connect(&newer).unwrap();
    raw.insert(
        firl::store::backend::Tree::Meta,
        b"schema_version",
        99u32.to_be_bytes().to_vec(),
    )
    .unwrap();
    let err = Store::open_etcd(place.dir.path(), &newer)
        .err()
        .expect("refused");
    assert!(format!("{err:#}").contains("schema version 99"), "{err:#}");
}

#[test]
fn skills_tasks_demos_fit_act_and_restart_on_sled() {
    skills_tasks_demos_fit_act_and_restart(Backend::Sled);
}

#[test]
fn skills_tasks_demos_fit_act_and_restart_on_etcd() {
    skills_tasks_demos_fit_act_and_restart(Backend::Etcd);
}

fn skills_tasks_demos_fit_act_and_restart(backend: Backend) {
    let place = Place::new(backend);
    let spec = TaskSpec::open_doors(vec![Color::Red]);
    let controller_version = {
        let lib = Library::new(place.open().unwrap(), Limits::default());
        let v1 = block(lib.put_skill(new_skill(Color::Red))).unwrap();
        let same = block(lib.put_skill(new_skill(Color::Red))).unwrap();
        let retouched = NewSkill {
            description: "retouched".into(),
            ..new_skill(Color::Red)
        };
        let v2 = block(lib.put_skill(retouched)).unwrap();
        assert_eq!((v1.version, same.version, v2.version), (1, 1, 2));
        block(lib.put_skill(new_skill(Color::Blue))).unwrap();
        let task = TaskRecord {
            name: "red-door".into(),
            description: String::new(),
            pool: vec![
                SkillRefRecord {
                    name: "open-red".into(),
                    version: 0,
                },
                SkillRefRecord {
                    name: "open-blue".into(),
                    version: 1,
                },
            ],
            input: InputChoice::Minimal,
            options: FirlOptions::default(),
            auto_refit: false,
            controller_version: 0,
            created_ms: now_ms(),
            updated_ms: now_ms(),
            notices: Vec::new(),
            rollout: Default::default(),
            rollout_state: Default::default(),
            learn_from_corrections: false,
        };
        block(lib.create_task(task.clone())).unwrap();
        assert!(matches!(
            block(lib.create_task(task)),
            Err(ServiceError::AlreadyExists(_))
        ));
        let demo = record_with_instructor(&spec, 1, 7).demonstrations.remove(0);
        // Bad input is refused with the field named, and nothing is stored.
        let mut bad: Vec<RawStep> = demo.steps.iter().map(RawStep::from).collect();
        bad[0].observation.pop();
        let err = block(lib.add_demo("red-door", String::new(), vec![], 0, bad))
            .err()
            .unwrap();
        assert!(err.to_string().contains("steps[0].observation"), "{err}");
        let steps = demo.steps.iter().map(RawStep::from).collect();
        block(lib.add_demo("red-door", "instructor".into(), vec![], 0, steps)).unwrap();
        assert_eq!(lib.demos("red-door").unwrap().len(), 1);

        let record = match lib
            // Job 0: a fit outside any job (a job's fit stores only while its claim holds).
            .fit_blocking("red-door", 0, false, &mut |_, _| true)
            .unwrap()
        {
            FitOutcome::Stored(record) => *record,
            FitOutcome::Refused { reason, .. } => {
                panic!("the gate refused an honest fit: {reason}")
            }
        };
        let report = record
            .report
            .as_ref()
            .expect("a new controller keeps its fit report");
        assert!(report.gate.passed, "{:?}", report.gate);
        assert_eq!(
            record.skills[0],
            SkillRefRecord {
                name: "open-red".into(),
                version: 2
            }
        );
        block(lib.controller_fitted("red-door", record.version)).unwrap();
        let live = lib.live_controller("red-door", 0).unwrap();
        // Play episodes through the controller: it must pick the red skill and succeed.
        let mut successes = 0;
        for seed in 0..40 {
            let mut ep = spec.generate(900_000 + seed);
            while !ep.is_done() {
                let input = ActInput {
                    observation: Observation::image(ep.observe()),
                    minimal: ep.minimal_obs(),
                    features: ep.features(),
                };
                let d = live.decide(&[input]).unwrap().remove(0);
                assert_eq!(d.skill, 0, "weights {:?}", d.weights);
                let action = d.action.discrete().unwrap();
                ep.step(firl::env::Action::from_index(action).unwrap());
            }
            successes += ep.is_success() as usize;
        }
        assert!(successes >= 30, "{successes}/40");
        record.version
    };
    // Restart on the same library: everything acknowledged is there.
    let lib = Library::new(place.open().unwrap(), Limits::default());
    assert_eq!(lib.skill_versions("open-red").unwrap().len(), 2);
    assert_eq!(
        lib.task("red-door").unwrap().controller_version,
        controller_version
    );
    assert_eq!(
        lib.demos("red-door").unwrap()[0].steps_count as usize,
        lib.demo_steps(&lib.demos("red-door").unwrap()[0])
            .unwrap()
            .len()
    );
    lib.live_controller("red-door", 0).unwrap();
    let first = firl::service::paging::Page::new(1, "").unwrap();
    let (skills, next) = lib.list_skills(&Default::default(), first).unwrap();
    assert_eq!((skills.len(), skills[0].name.as_str()), (1, "open-blue"));
    assert_eq!(next.as_deref(), Some("open-blue"));
}
