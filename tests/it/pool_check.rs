//! `check_pool`: the committed pool on a 2-door task, and crafted pools whose failures are
//! known in advance (a skill that only turns loops; a skill for the wrong colour opens a wrong door).

use burn::prelude::Device;
use firl::env::{Action, Color, TaskSpec};
use firl::learn::pool_check::{check_planners, check_pool};
use firl::learn::skills::load_color_pool;
use firl::policy::{LayerWeights, MlpConfig, Skill, SkillPackage};
use std::path::Path;

fn committed_pool() -> Vec<Skill> {
    load_color_pool(&Path::new(env!("CARGO_MANIFEST_DIR")).join("skills")).unwrap()
}

/// A linear skill whose output ignores the observation and always prefers `action`.
fn constant_skill(like: &SkillPackage, action: Action) -> Skill {
    let mut bias = vec![0.0; Action::COUNT];
    bias[action as usize] = 1.0;
    let config = MlpConfig::new(vec![147, Action::COUNT]);
    let layer = LayerWeights {
        inputs: 147,
        outputs: Action::COUNT,
        weight: vec![0.0; 147 * Action::COUNT],
        bias,
    };
    let net = config.init_with(&[layer], &Device::flex()).unwrap();
    Skill::from_net(like.meta.clone(), config, net)
}

#[test]
fn committed_pool_accounts_for_every_episode() {
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    let c = check_pool(&committed_pool(), &spec, 100, 77);
    assert_eq!(c.successes + c.loops + c.slow + c.wrong_doors, c.episodes);
    // Nothing beats the instructor's optimum, on success or on length.
    assert!(c.successes <= c.optimum_successes);
    assert!(c.mean_length >= c.optimum_length);
    assert!(c.success_rate() > 0.85, "{c:?}");
    assert!(c.stages_in_view + c.stages_out_of_view >= 2 * c.successes);
    // The second door is often out of view but was seen during the first stage.
    assert!(c.stages_remembered > 0 && c.stages_remembered <= c.stages_out_of_view);
}

#[test]
fn a_skill_that_only_turns_fails_every_episode_as_a_loop() {
    let mut pool = committed_pool();
    pool[Color::Red.index()] = constant_skill(&pool[0].package, Action::Left);
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    let c = check_pool(&pool, &spec, 20, 5);
    assert_eq!((c.successes, c.loops, c.slow, c.wrong_doors), (0, 20, 0, 0));
}

#[test]
fn the_wrong_colour_skill_opens_a_wrong_door() {
    let mut pool = committed_pool();
    let blue =
        SkillPackage::load(&Path::new(env!("CARGO_MANIFEST_DIR")).join("skills/blue")).unwrap();
    pool[Color::Red.index()] = Skill::new(blue).unwrap();
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue]);
    let c = check_pool(&pool, &spec, 30, 9);
    assert_eq!(c.successes, 0);
    assert!(c.wrong_doors >= 25, "{c:?}");
    assert_eq!(c.successes + c.loops + c.slow + c.wrong_doors, c.episodes);
}

#[test]
fn single_door_planners_reach_the_optimum() {
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
    let c = check_planners(&spec, 40, 11);
    assert_eq!(c.successes, c.optimum_successes, "{c:?}");
    assert_eq!((c.excess_in_view, c.excess_out_of_view), (0.0, 0.0));
}
