//! A real learning check: a small PPO run must clearly beat a random policy.

use firl::env::{Color, TaskKind, TaskSpec};
use firl::learn::eval::{RandomAgent, evaluate};
use firl::learn::ppo::PpoConfig;
use firl::learn::skills::train_color_skill;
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
    let run = |seed| {
        train_color_skill(
            &[(0, spec.clone())],
            &spec,
            &tiny_ppo(seed),
            None,
            10,
            &mut |_| {},
        )
        .unwrap()
        .package
        .weights
    };
    let first = run(4);
    assert_eq!(first, run(4), "same seed, same weights");
    assert_ne!(first, run(5), "another seed, other weights");
}

#[test]
fn continuing_from_a_package_starts_from_its_weights() {
    let spec = TaskSpec::open_one_door(Color::Red);
    let trained = train_color_skill(
        &[(0, spec.clone())],
        &spec,
        &tiny_ppo(4),
        None,
        10,
        &mut |_| {},
    )
    .unwrap()
    .package;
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
    let cont = train_color_skill(
        &[(0, spec.clone())],
        &spec,
        &frozen,
        Some(&base),
        10,
        &mut |_| {},
    )
    .unwrap()
    .package;
    assert_eq!(cont.weights, base.weights);
    let init = cont.meta.training.as_ref().unwrap().init.clone().unwrap();
    assert_eq!(init.weights_sha256, base.meta.weights_sha256);
    let (steps, _) = cont.meta.training.as_ref().unwrap().total_env_steps();
    assert_eq!(steps, 2 * 4096);
    // Training the actor too moves it.
    let moved = train_color_skill(
        &[(0, spec.clone())],
        &spec,
        &tiny_ppo(8),
        Some(&base),
        10,
        &mut |_| {},
    )
    .unwrap()
    .package;
    assert_ne!(moved.weights, base.weights);
}
