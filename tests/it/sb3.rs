//! Stable-Baselines3 policies as they are: fixtures made by `scripts/sb3_fixtures.py` with
//! real PyTorch and SB3 (state dicts with SB3's own tensor names, and `model.predict(obs,
//! deterministic=True)` on every fixture observation). firl must take the same actions, in
//! the library and through the real server.

use firl::api::v1 as pb;
use firl::client::Client;
use firl::policy::sb3::{Sb3Policy, weights_from_sb3};
use firl::policy::{
    ActionSpec, Activation, MlpConfig, ObservationKind, ObservationSpec, Skill, SkillAction,
    SkillMeta, SkillPackage,
};
use firl::server::{ServeConfig, start};
use serde_json::Value;
use std::path::PathBuf;

const MODELS: [&str; 7] = [
    "ppo_cartpole",
    "a2c_cartpole",
    "ppo_pendulum",
    "sac_pendulum",
    "td3_pendulum",
    "dqn_cartpole",
    "ppo_minigrid_flat",
];
/// Continuous actions: torch's and Rust's tanh and sums may differ in the last bits.
const TOLERANCE: f32 = 1e-5;

struct Fixture {
    name: String,
    bytes: Vec<u8>,
    meta: Value,
    observations: Vec<Vec<f32>>,
    actions: Vec<SkillAction>,
}

fn fixture(name: &str) -> Fixture {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/sb3");
    let bytes = std::fs::read(dir.join(format!("{name}.safetensors"))).unwrap();
    let meta: Value =
        serde_json::from_slice(&std::fs::read(dir.join(format!("{name}.json"))).unwrap()).unwrap();
    assert_eq!(
        firl::policy::skill::sha256_hex(&bytes),
        meta["sha256"].as_str().unwrap(),
        "{name}: the weights are the ones predict ran on"
    );
    let floats = |v: &Value| -> Vec<f32> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap() as f32)
            .collect()
    };
    let observations = meta["observations"]
        .as_array()
        .unwrap()
        .iter()
        .map(floats)
        .collect();
    let actions = meta["actions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|a| match a.as_u64() {
            Some(i) => SkillAction::Discrete(i as usize),
            None => SkillAction::Continuous(floats(a)),
        })
        .collect();
    Fixture {
        name: name.into(),
        bytes,
        meta,
        observations,
        actions,
    }
}

impl Fixture {
    fn action_spec(&self) -> ActionSpec {
        let space = &self.meta["action_space"];
        let floats = |v: &Value| -> Vec<f32> {
            v.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect()
        };
        match space["kind"].as_str().unwrap() {
            "discrete" => ActionSpec::Discrete {
                n: space["n"].as_u64().unwrap() as usize,
            },
            _ => ActionSpec::Continuous {
                low: floats(&space["low"]),
                high: floats(&space["high"]),
                tanh_squash: self.meta["squash"].as_bool().unwrap(),
            },
        }
    }

    /// SB3 feeds flat Box observations raw; the MiniGrid one is declared as MiniGrid's image
    /// read without scaling, so it can join a pool of firl's grid skills.
    fn observation_spec(&self) -> ObservationSpec {
        let len = self.observations[0].len();
        if self.name == "ppo_minigrid_flat" {
            ObservationSpec {
                kind: ObservationKind::Minigrid,
                shape: vec![7, 7, 3],
                scale: vec![1.0],
                offset: Vec::new(),
                clip: None,
            }
        } else {
            ObservationSpec::float_box(len)
        }
    }

    fn assert_same(&self, got: &[SkillAction], how: &str) {
        assert_eq!(got.len(), self.actions.len());
        for (i, (a, want)) in got.iter().zip(&self.actions).enumerate() {
            match (a, want) {
                (SkillAction::Discrete(a), SkillAction::Discrete(w)) => {
                    assert_eq!(a, w, "{} {how}: observation {i}", self.name)
                }
                (SkillAction::Continuous(a), SkillAction::Continuous(w)) => {
                    assert_eq!(a.len(), w.len());
                    for (x, y) in a.iter().zip(w) {
                        assert!(
                            (x - y).abs() <= TOLERANCE,
                            "{} {how}: observation {i}: {a:?} vs SB3 {w:?}",
                            self.name
                        );
                    }
                }
                _ => panic!("{} {how}: action kinds differ", self.name),
            }
        }
    }
}

#[test]
fn sb3_actors_take_the_actions_of_sb3_predict() {
    for name in MODELS {
        let f = fixture(name);
        let (layers, policy) = weights_from_sb3(&f.bytes).unwrap();
        let expected = match f.meta["algorithm"].as_str().unwrap() {
            "PPO" | "A2C" => Sb3Policy::ActorCritic,
            "SAC" => Sb3Policy::Sac,
            "TD3" => Sb3Policy::Td3,
            "DQN" => Sb3Policy::Dqn,
            other => panic!("{other}"),
        };
        assert_eq!(policy, expected, "{name}");
        let hidden: Vec<usize> = f.meta["net_arch"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_u64().unwrap() as usize)
            .collect();
        assert_eq!(layers.len(), hidden.len() + 1, "{name}: actor layers only");
        let activation = match f.meta["activation"].as_str().unwrap() {
            "relu" => Activation::Relu,
            _ => Activation::Tanh,
        };
        let sizes = [
            vec![layers[0].inputs],
            layers.iter().map(|l| l.outputs).collect(),
        ]
        .concat();
        let package = SkillPackage {
            meta: SkillMeta {
                format: firl::policy::skill::SKILL_FORMAT.into(),
                version: firl::policy::skill::SKILL_VERSION,
                name: name.into(),
                description: String::new(),
                observation: f.observation_spec(),
                action: f.action_spec(),
                weights_sha256: String::new(),
                training: None,
                eval: None,
            },
            network: MlpConfig::new(sizes).with_activation(activation),
            weights: layers,
        };
        package.validate().unwrap();
        let skill = Skill::new(package).unwrap();
        let layout = skill.package.meta.observation.layout();
        let obs: Vec<_> = f
            .observations
            .iter()
            .map(|o| layout.decode("o", o).unwrap())
            .collect();
        let refs: Vec<_> = obs.iter().collect();
        f.assert_same(&skill.act(&refs), "Skill::act");
    }
}

#[test]
fn sb3_state_dicts_without_an_actor_are_refused() {
    let f = fixture("ppo_cartpole");
    let st = safetensors::SafeTensors::deserialize(&f.bytes).unwrap();
    let kept: Vec<(String, safetensors::tensor::TensorView<'_>)> = st
        .tensors()
        .into_iter()
        .filter(|(n, _)| !n.starts_with("action_net"))
        .collect();
    let bytes = safetensors::serialize(kept, None).unwrap();
    let err = weights_from_sb3(&bytes).unwrap_err().to_string();
    assert!(err.contains("no Stable-Baselines3 actor"), "{err}");
}

async fn put(
    client: &mut Client,
    f: &Fixture,
    action: ActionSpec,
) -> Result<pb::SkillVersion, tonic::Status> {
    let spec = f.observation_spec();
    let action = match action {
        ActionSpec::Discrete { n } => {
            pb::action_spec::Kind::Discrete(pb::DiscreteActions { n: n as u32 })
        }
        ActionSpec::Continuous {
            low,
            high,
            tanh_squash,
        } => pb::action_spec::Kind::Continuous(pb::ContinuousActions {
            low,
            high,
            tanh_squash,
        }),
    };
    let manifest = pb::SkillManifest {
        name: f.name.replace('_', "-"),
        description: format!("SB3 {} as saved", f.meta["algorithm"]),
        labels: Default::default(),
        observation: Some(pb::ObservationSpec {
            kind: spec.kind.name().into(),
            shape: spec.shape.iter().map(|&s| s as u32).collect(),
            // Left empty for the box kind: SB3 does not normalise flat Box observations.
            scale: if spec.kind == ObservationKind::Box {
                Vec::new()
            } else {
                spec.scale.clone()
            },
            offset: Vec::new(),
            clip: 0.0,
        }),
        action: Some(pb::ActionSpec { kind: Some(action) }),
        // Sizes and activation left to the server: read from the tensors, SB3's defaults.
        network: Some(pb::NetworkConfig::default()),
        weights_format: pb::WeightsFormat::Sb3PolicySafetensors as i32,
        weights_sha256: firl::policy::skill::sha256_hex(&f.bytes),
        breaking_change: false,
    };
    super::service::put_skill(client, manifest, &f.bytes).await
}

/// Uploads an SB3 skill with default network settings, teaches a one-skill task from a
/// demonstration of SB3's own actions, and acts through the server on every fixture
/// observation.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sb3_skills_serve_sb3_actions_through_the_server() {
    let dir = tempfile::tempdir().unwrap();
    let server = start(&ServeConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        data_dir: dir.path().to_path_buf(),
        seed_builtin_skills: false,
        ..ServeConfig::default()
    })
    .await
    .unwrap();
    let mut client = Client::connect(&format!("http://{}", server.addr))
        .await
        .unwrap();
    // SAC squashes with tanh: a manifest that says otherwise is refused, naming the field.
    let sac = fixture("sac_pendulum");
    let mut wrong = sac.action_spec();
    if let ActionSpec::Continuous { tanh_squash, .. } = &mut wrong {
        *tanh_squash = false;
    }
    let err = put(&mut client, &sac, wrong).await.unwrap_err();
    assert_eq!(err.code(), tonic::Code::InvalidArgument);
    assert!(err.message().contains("tanh_squash"), "{err:?}");

    for name in [
        "ppo_minigrid_flat",
        "sac_pendulum",
        "ppo_pendulum",
        "dqn_cartpole",
    ] {
        let f = fixture(name);
        let stored = put(&mut client, &f, f.action_spec()).await.unwrap();
        let hidden = f.meta["net_arch"].as_array().unwrap().len();
        let network = stored.network.unwrap();
        assert_eq!(
            network.sizes.len(),
            hidden + 2,
            "{name}: sizes read from the tensors"
        );
        assert_eq!(
            network.activation,
            f.meta["activation"].as_str().unwrap(),
            "{name}: SB3's default activation"
        );
        let task = format!("{}-task", stored.name);
        client
            .tasks
            .create_task(pb::CreateTaskRequest {
                spec: Some(pb::TaskSpec {
                    name: task.clone(),
                    description: String::new(),
                    pool: vec![pb::SkillRef {
                        name: stored.name.clone(),
                        version: 0,
                    }],
                    observation: None,
                    fit: Some(pb::FitConfig {
                        max_epochs: 200,
                        ..Default::default()
                    }),
                    auto_refit: false,
                    rollout: None,
                    learn_from_corrections: false,
                }),
            })
            .await
            .unwrap();
        let steps: Vec<pb::DemoStep> = f
            .observations
            .iter()
            .zip(&f.actions)
            .take(20)
            .enumerate()
            .map(|(t, (o, a))| pb::DemoStep {
                observation: o.clone(),
                minimal: vec![0.0],
                features: Vec::new(),
                action: a.discrete().unwrap_or(0) as u32,
                continuous_action: a.continuous().map_or(Vec::new(), <[f32]>::to_vec),
                reward: (t == 19) as u8 as f32,
            })
            .collect();
        client
            .demos
            .upload_demonstration(tokio_stream::iter(vec![pb::UploadDemonstrationRequest {
                header: Some(pb::DemoHeader {
                    task: task.clone(),
                    feature_names: Vec::new(),
                    description: "SB3 predict".into(),
                    ..Default::default()
                }),
                steps,
            }]))
            .await
            .unwrap();
        let job = client.fit(&task).await.unwrap();
        assert_eq!(
            job.state,
            pb::JobState::Succeeded as i32,
            "{name}: {}",
            job.error
        );
        let replies = client
            .acting
            .act_batch(pb::ActBatchRequest {
                task: task.clone(),
                controller_version: 0,
                observations: f
                    .observations
                    .iter()
                    .map(|o| pb::Observation {
                        observation: o.clone(),
                        minimal: vec![0.0],
                        features: Vec::new(),
                    })
                    .collect(),
            })
            .await
            .unwrap()
            .into_inner()
            .actions;
        let got: Vec<SkillAction> = replies
            .iter()
            .map(|r| {
                if r.continuous_action.is_empty() {
                    SkillAction::Discrete(r.action as usize)
                } else {
                    SkillAction::Continuous(r.continuous_action.clone())
                }
            })
            .collect();
        f.assert_same(&got, "through the server");
    }
    // A box observation of the wrong length is refused, naming the field.
    let err = client
        .acting
        .act(pb::ActRequest {
            task: "sac-pendulum-task".into(),
            controller_version: 0,
            observation: Some(pb::Observation {
                observation: vec![0.0; 4],
                minimal: vec![0.0],
                features: Vec::new(),
            }),
            ..Default::default()
        })
        .await
        .unwrap_err();
    assert_eq!(err.code(), tonic::Code::InvalidArgument);
    assert!(
        err.message().contains("observation.observation: 4 values"),
        "{err:?}"
    );
}

/// `ppo_cartpole_vecnorm`'s VecNormalize statistics as `put_sb3_skill` declares them
/// (`clients/python/src/firl/skills.py`, `vec_normalize_spec`): offset f32(mean), scale
/// f32(sqrt(var + epsilon)) computed in f64, clip f32(clip_obs).
fn vec_normalize_spec(f: &Fixture) -> ObservationSpec {
    let vn = &f.meta["vec_normalize"];
    let f64s = |v: &Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let eps = vn["epsilon"].as_f64().unwrap();
    ObservationSpec {
        kind: ObservationKind::Box,
        shape: vec![f.observations[0].len()],
        scale: f64s(&vn["var"])
            .iter()
            .map(|v| (v + eps).sqrt() as f32)
            .collect(),
        offset: f64s(&vn["mean"]).iter().map(|&m| m as f32).collect(),
        clip: Some(vn["clip_obs"].as_f64().unwrap() as f32),
    }
}

/// The distance of two finite f32 in representable steps.
fn ulps(a: f32, b: f32) -> u32 {
    let key = |v: f32| {
        let i = v.to_bits() as i32;
        if i < 0 { -(i & i32::MAX) } else { i }
    };
    key(a).abs_diff(key(b))
}

/// A model trained under VecNormalize: the declared normalisation (offset, scale, clip)
/// gives the network SB3's inputs up to the last float bits the fixture measured, and the
/// actions of `model.predict(venv.normalize_obs(raw))` on every raw observation, in the
/// library and through the server (ActSkill), where the clip is stored and survives a
/// restart. Without the normalisation the same weights act otherwise.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vec_normalize_statistics_make_the_actions_of_predict_on_normalised_inputs() {
    let f = fixture("ppo_cartpole_vecnorm");
    let spec = vec_normalize_spec(&f);
    spec.validate().unwrap();
    let normalised: Vec<Vec<f32>> = f.meta["normalized_observations"]
        .as_array()
        .unwrap()
        .iter()
        .map(|o| {
            o.as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap() as f32)
                .collect()
        })
        .collect();
    let layout = spec.layout();
    let (mut same, mut total, mut most, mut clamped) = (0, 0, 0, 0);
    for (raw, want) in f.observations.iter().zip(&normalised) {
        let mut got = vec![0.0; spec.len()];
        spec.encode(&layout.decode("o", raw).unwrap(), &mut got);
        for (&g, &w) in got.iter().zip(want) {
            same += usize::from(g.to_bits() == w.to_bits());
            total += 1;
            most = most.max(ulps(g, w));
            clamped += usize::from(w.abs() == 10.0);
        }
    }
    let measured = &f.meta["service_normalisation"];
    println!(
        "VecNormalize inputs: {same} of {total} values bit-identical to SB3's, at most {most} ulps apart; {clamped} values clamped"
    );
    // The Rust normalisation is the float32 formula the fixture script measured, op for op.
    assert_eq!(same as u64, measured["bit_identical"].as_u64().unwrap());
    assert_eq!(total as u64, measured["values"].as_u64().unwrap());
    assert_eq!(u64::from(most), measured["max_ulps"].as_u64().unwrap());
    assert!(clamped >= 10, "the clip is exercised: {clamped} values");

    let dir = tempfile::tempdir().unwrap();
    let config = ServeConfig {
        listen: "127.0.0.1:0".parse().unwrap(),
        data_dir: dir.path().to_path_buf(),
        seed_builtin_skills: false,
        ..ServeConfig::default()
    };
    let server = start(&config).await.unwrap();
    let mut client = Client::connect(&format!("http://{}", server.addr))
        .await
        .unwrap();
    let manifest = |name: &str, spec: &ObservationSpec| pb::SkillManifest {
        name: name.into(),
        description: "SB3 PPO under VecNormalize".into(),
        labels: Default::default(),
        observation: Some(pb::ObservationSpec {
            kind: "box".into(),
            shape: spec.shape.iter().map(|&s| s as u32).collect(),
            scale: spec.scale.clone(),
            offset: spec.offset.clone(),
            clip: spec.clip.unwrap_or(0.0),
        }),
        action: Some(pb::ActionSpec {
            kind: Some(pb::action_spec::Kind::Discrete(pb::DiscreteActions {
                n: 2,
            })),
        }),
        network: Some(pb::NetworkConfig::default()),
        weights_format: pb::WeightsFormat::Sb3PolicySafetensors as i32,
        weights_sha256: firl::policy::skill::sha256_hex(&f.bytes),
        breaking_change: false,
    };
    let stored = super::service::put_skill(&mut client, manifest("vecnorm", &spec), &f.bytes)
        .await
        .unwrap();
    let observation = stored.observation.unwrap();
    assert_eq!(
        (observation.offset, observation.scale, observation.clip),
        (spec.offset.clone(), spec.scale.clone(), 10.0)
    );
    let raw = ObservationSpec::float_box(spec.len());
    super::service::put_skill(&mut client, manifest("raw", &raw), &f.bytes)
        .await
        .unwrap();
    async fn act(client: &mut Client, skill: &str, f: &Fixture) -> Vec<SkillAction> {
        let request = pb::ActSkillRequest {
            skill: skill.into(),
            version: 0,
            observations: f
                .observations
                .iter()
                .map(|o| pb::Observation {
                    observation: o.clone(),
                    ..Default::default()
                })
                .collect(),
        };
        let reply = client.acting.act_skill(request).await.unwrap().into_inner();
        reply
            .actions
            .iter()
            .map(|a| SkillAction::Discrete(a.action as usize))
            .collect()
    }
    f.assert_same(&act(&mut client, "vecnorm", &f).await, "through the server");
    let unnormalised = act(&mut client, "raw", &f).await;
    let differ = unnormalised
        .iter()
        .zip(&f.actions)
        .filter(|(a, b)| a != b)
        .count();
    println!(
        "without the normalisation {differ} of {} actions differ",
        f.actions.len()
    );
    assert!(differ > 0);

    server.stop().await.unwrap();
    let server = start(&config).await.unwrap();
    let mut client = Client::connect(&format!("http://{}", server.addr))
        .await
        .unwrap();
    let got = client
        .skills
        .get_skill(pb::GetSkillRequest {
            name: "vecnorm".into(),
            version: 0,
            include_weights: false,
        })
        .await
        .unwrap()
        .into_inner()
        .skill
        .unwrap();
    assert_eq!(
        got.observation.unwrap().clip,
        10.0,
        "stored with the version"
    );
    f.assert_same(&act(&mut client, "vecnorm", &f).await, "after a restart");
    server.stop().await.unwrap();
}
