//! A real learning check: a small PPO run must clearly beat a random policy.

use firl::demo::record_with_instructor;
use firl::env::{Color, Episode, TaskKind, TaskSpec};
use firl::learn::eval::{RandomAgent, evaluate};
use firl::learn::firl::{FitConfig, match_table};
use firl::learn::ppo::PpoConfig;
use firl::learn::skills::train_color_skill;
use firl::policy::Observation;
use firl::policy::skill::ObservationSpec;
use firl::policy::{Skill, SkillPackage};
use rand::SeedableRng;

#[test]
fn ppo_skill_beats_random_and_round_trips_as_a_package() {
    let mut spec = TaskSpec::open_one_door(Color::Green);
    spec.kind = TaskKind::OpenOneDoor {
        target: Color::Green,
        min_others: 0,
        max_others: 0,
    };
    let cfg = PpoConfig {
        total_steps: 150_000,
        seed: 3,
        learning_rate: 1e-3,
        eval_every: 50_000,
        eval_episodes: 100,
        ..PpoConfig::default()
    };
    let trained =
        train_color_skill(&[(0, spec.clone())], &spec, &cfg, None, 300, &mut |_| {}).unwrap();
    let learned = trained.package.meta.eval.clone().expect("evaluated");
    let random = evaluate(
        &mut RandomAgent(rand_chacha::ChaCha8Rng::seed_from_u64(9)),
        &spec,
        300,
        learned.seed,
    );
    assert!(
        learned.success_rate >= 0.6 && learned.success_rate >= random.success_rate + 0.4,
        "PPO {:.3} vs random {:.3}",
        learned.success_rate,
        random.success_rate
    );
    assert!(learned.mean_return > random.mean_return + 0.4);

    // The package written to disk reloads bit-exactly (checksum verified) and acts the same.
    let dir = tempfile::tempdir().unwrap();
    trained.package.save(dir.path()).unwrap();
    let loaded = SkillPackage::load(dir.path()).unwrap();
    assert_eq!(loaded.weights, trained.package.weights);
    let mut reloaded = Skill::new(loaded).unwrap();
    let again = evaluate(&mut reloaded, &spec, 300, learned.seed);
    assert_eq!(again.success_rate, learned.success_rate);

    // A flipped byte in the weights is caught by the checksum.
    let path = dir.path().join("weights.safetensors");
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&path, bytes).unwrap();
    assert!(
        SkillPackage::load(dir.path())
            .unwrap_err()
            .to_string()
            .contains("checksum")
    );
}

/// A single-stage training run of `cfg` on `spec` (10 final evaluation episodes).
fn tiny_skill(spec: &TaskSpec, cfg: &PpoConfig, init: Option<&SkillPackage>) -> SkillPackage {
    train_color_skill(&[(0, spec.clone())], spec, cfg, init, 10, &mut |_| {})
        .unwrap()
        .package
}

fn tiny_ppo(seed: u64) -> PpoConfig {
    PpoConfig {
        total_steps: 4096,
        n_envs: 8,
        n_steps: 64,
        hidden: vec![16],
        cell_embed: 20,
        eval_every: 0,
        revisit_penalty: 0.1,
        seed,
        ..PpoConfig::default()
    }
}

#[test]
fn ppo_runs_reproduce_from_their_seed() {
    let spec = TaskSpec::open_one_door(Color::Red);
    let run = |seed| tiny_skill(&spec, &tiny_ppo(seed), None).weights;
    let first = run(4);
    assert_eq!(first, run(4), "same seed, same weights");
    assert_ne!(first, run(5), "another seed, other weights");
}

#[test]
fn continuing_from_a_package_starts_from_its_weights() {
    let spec = TaskSpec::open_one_door(Color::Red);
    let trained = tiny_skill(&spec, &tiny_ppo(4), None);
    let dir = tempfile::tempdir().unwrap();
    trained.save(dir.path()).unwrap();
    let base = SkillPackage::load(dir.path()).unwrap();
    assert!(!base.meta.weights_sha256.is_empty());
    // With every update spent on the critic the actor must come back unchanged, which checks
    // that the exported weights are split back into the training network exactly.
    let frozen = PpoConfig {
        critic_warmup_updates: 100,
        ..tiny_ppo(8)
    };
    let cont = tiny_skill(&spec, &frozen, Some(&base));
    assert_eq!(cont.weights, base.weights);
    let init = cont.meta.training.as_ref().unwrap().init.clone().unwrap();
    assert_eq!(init.weights_sha256, base.meta.weights_sha256);
    let (steps, _) = cont.meta.training.as_ref().unwrap().total_env_steps();
    assert_eq!(steps, 2 * 4096);
    // Training the actor too moves it.
    let moved = tiny_skill(&spec, &tiny_ppo(8), Some(&base));
    assert_ne!(moved.weights, base.weights);
}

/// `old` and `new` choose the same action on every step (up to 10) of 40 episodes of `spec`
/// from `first_seed` on, played by `old`.
fn assert_same_actions(old: &Skill, new: &Skill, spec: &TaskSpec, first_seed: u64) {
    let mut live: Vec<Episode> = (0..40).map(|k| spec.generate(first_seed + k)).collect();
    for step in 0..10 {
        let refs: Vec<&Episode> = live.iter().filter(|e| !e.is_done()).collect();
        if refs.is_empty() {
            break;
        }
        let actions = old.act_episodes(&refs);
        assert_eq!(actions, new.act_episodes(&refs), "step {step}");
        for (ep, action) in live.iter_mut().filter(|e| !e.is_done()).zip(actions) {
            ep.step(action);
        }
    }
}

#[test]
fn a_skill_widened_with_door_memory_acts_as_before_until_trained() {
    let spec = TaskSpec::open_one_door(Color::Red);
    let base = tiny_skill(&spec, &tiny_ppo(4), None);
    let memory = |critic_warmup_updates| PpoConfig {
        door_memory: true,
        prior_sighting_share: 0.5,
        critic_warmup_updates,
        ..tiny_ppo(8)
    };
    let widened = tiny_skill(&spec, &memory(100), Some(&base));
    assert!(widened.meta.observation.reads_door_memory());
    assert_eq!(widened.network.sizes[0], 147 + 24);
    let (old, new) = (
        Skill::new(base.clone()).unwrap(),
        Skill::new(widened).unwrap(),
    );
    // Same actions on every step of some episodes, whatever the memory holds.
    assert_same_actions(&old, &new, &spec, 700);
    // Training the actor makes the body read the memory features.
    let trained = tiny_skill(&spec, &memory(0), Some(&base));
    let body = &trained.weights[1];
    let memory_columns = (0..body.outputs)
        .flat_map(|o| body.weight[o * body.inputs + 980..(o + 1) * body.inputs].iter())
        .filter(|w| **w != 0.0)
        .count();
    assert!(memory_columns > 0, "the memory features are still ignored");
}

#[test]
fn a_skill_widened_to_wider_hidden_layers_acts_as_before_until_trained() {
    let spec = TaskSpec::open_one_door(Color::Green);
    let base = tiny_skill(&spec, &tiny_ppo(4), None);
    let wider = |critic_warmup_updates| PpoConfig {
        hidden: vec![32],
        critic_warmup_updates,
        ..tiny_ppo(8)
    };
    let widened = tiny_skill(&spec, &wider(100), Some(&base));
    assert_eq!(widened.network.sizes, vec![147, 980, 32, 7]);
    let (old, new) = (
        Skill::new(base.clone()).unwrap(),
        Skill::new(widened).unwrap(),
    );
    assert_same_actions(&old, &new, &spec, 900);
    // Training the actor makes the output layer read the new units.
    let trained = tiny_skill(&spec, &wider(0), Some(&base));
    let out = trained.weights.last().unwrap();
    let new_columns = (0..out.outputs)
        .flat_map(|o| out.weight[o * out.inputs + 16..(o + 1) * out.inputs].iter())
        .filter(|w| **w != 0.0)
        .count();
    assert!(new_columns > 0, "the new hidden units are still ignored");
    // What cannot continue the package is refused, naming it.
    let refused = |cfg: PpoConfig, init: &SkillPackage| {
        train_color_skill(
            &[(0, spec.clone())],
            &spec,
            &cfg,
            Some(init),
            10,
            &mut |_| {},
        )
        .err()
        .unwrap()
        .to_string()
    };
    let narrower = PpoConfig {
        hidden: vec![8],
        ..tiny_ppo(8)
    };
    let err = refused(narrower, &base);
    assert!(
        err.contains("--init open-green") && err.contains("cannot widen"),
        "{err}"
    );
    let with_memory = tiny_skill(
        &spec,
        &PpoConfig {
            door_memory: true,
            ..tiny_ppo(8)
        },
        Some(&base),
    );
    let err = refused(tiny_ppo(9), &with_memory);
    assert!(err.contains("reads 24 values after the image"), "{err}");
}

#[test]
fn demonstrations_carry_the_door_memory_memory_skills_need() {
    let spec = TaskSpec::open_one_door(Color::Red);
    let base = tiny_skill(&spec, &tiny_ppo(4), None);
    let cfg = PpoConfig {
        door_memory: true,
        ..tiny_ppo(9)
    };
    let skill = Skill::new(tiny_skill(&spec, &cfg, Some(&base))).unwrap();
    let task = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    let demos = record_with_instructor(&task, 1, 31);
    let steps = &demos.demonstrations[0].steps;
    assert!(steps.iter().all(|s| matches!(
        s.observation,
        Observation::Grid {
            door_memory: Some(_),
            ..
        }
    )));
    // The match table queries the skill on the recorded image and memory: the same actions
    // as the skill playing the replayed episode.
    let table = match_table(&[&skill], &[steps], &FitConfig::default()).unwrap();
    let mut ep = Episode::from_layout(&demos.demonstrations[0].start.layout).unwrap();
    for (t, step) in steps.iter().enumerate() {
        let acted = skill.act_episodes(&[&ep])[0] as usize;
        let demonstrated = step.action.discrete().unwrap();
        assert_eq!(table.matched[t] == 1.0, acted == demonstrated, "step {t}");
        ep.step(firl::env::Action::from_index(demonstrated).unwrap());
    }
    // Without the memory the error names the field.
    let mut bare = steps.clone();
    if let Observation::Grid { door_memory, .. } = &mut bare[1].observation {
        *door_memory = None;
    }
    let err = match_table(&[&skill], &[&bare], &FitConfig::default())
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("steps[1].door_memory"), "{err}");
}

#[test]
fn unseen_cell_skills_widen_exactly_and_read_what_demonstrations_recorded() {
    let spec = TaskSpec::open_one_door(Color::Blue);
    let doors = PpoConfig {
        door_memory: true,
        ..tiny_ppo(4)
    };
    let base = tiny_skill(&spec, &doors, None);
    let unseen = PpoConfig {
        unseen_cells: true,
        prior_view_share: 0.5,
        critic_warmup_updates: 100,
        ..doors.clone()
    };
    let widened = tiny_skill(&spec, &unseen, Some(&base));
    assert_eq!(widened.network.sizes[0], 147 + 24 + 4);
    assert_eq!(
        widened.meta.observation,
        ObservationSpec::minigrid_with_unseen_cells()
    );
    let (old, new) = (Skill::new(base).unwrap(), Skill::new(widened).unwrap());
    // Same actions as the door-memory skill until training teaches it to read the counts.
    let task = TaskSpec::open_doors(vec![Color::Blue, Color::Red]);
    let demos = record_with_instructor(&task, 1, 41);
    let steps = &demos.demonstrations[0].steps;
    assert!(steps.iter().all(|s| matches!(
        s.observation,
        Observation::Grid {
            unseen_cells: Some(_),
            ..
        }
    )));
    let mut ep = Episode::from_layout(&demos.demonstrations[0].start.layout).unwrap();
    let table = match_table(&[&new], &[steps], &FitConfig::default()).unwrap();
    for (t, step) in steps.iter().enumerate() {
        let acted = new.act_episodes(&[&ep])[0];
        assert_eq!(acted, old.act_episodes(&[&ep])[0], "step {t}");
        // The match table queries the skill on the recorded image, memory and counts.
        assert_eq!(
            table.matched[t] == 1.0,
            Some(acted as usize) == step.action.discrete(),
            "step {t}"
        );
        ep.step(firl::env::Action::from_index(step.action.discrete().unwrap()).unwrap());
    }
    let mut bare = steps.clone();
    if let Observation::Grid { unseen_cells, .. } = &mut bare[2].observation {
        *unseen_cells = None;
    }
    let err = match_table(&[&new], &[&bare], &FitConfig::default())
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("steps[2]") && err.contains("unseen_cells"),
        "{err}"
    );
}
