//! The buttons world against its Python port (`scripts/sb3_buttons_bench.py`, the task SB3's
//! side of the buttons PPO benchmark trains on): `tests/fixtures/buttons_port.json` holds
//! sixteen `PressOne(red)` training episodes of the real `RobotEnvs` (`Shaping::default()`),
//! each its initial `World`, its first observation and per step the action, the agent's
//! position, the observation, the task reward, the shaped reward and the episode's end, and
//! summary statistics of 2,000 seeded layouts of `TaskSpec::press_one(Color::Red)`.
//!
//! This test replays every recorded action through a fresh `RobotEnvs` and requires the
//! recorded outcome (floats within `TOLERANCE`: the range sensors go through the platform's
//! `sin`/`cos`), and the same layout statistics, so a change of the world, the task or the
//! shaping fails here until the fixture is regenerated, and then the port's check
//! (`python3 scripts/sb3_buttons_bench.py --check tests/fixtures/buttons_port.json`) fails
//! until the port follows. Regenerate (the actions are drawn afresh: the instructor with
//! random actions mixed in, a seeker of a wrong button, random actions, long runs of one
//! command that push into walls and buttons):
//!
//! ```sh
//! FIRL_REGENERATE_BUTTONS_PORT=1 cargo test --test firl buttons_port
//! ```

use firl::env::Color;
use firl::learn::buttons::vec_env::{RobotEnvs, Shaping};
use firl::learn::ppo::{EnvStep, VectorEnvs};
use firl::robot::instructor::Instructor;
use firl::robot::task::TaskKind;
use firl::robot::{ACTION_LEN, Episode, OBS_LEN, TaskSpec, World};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

const FIXTURE: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/buttons_port.json"
);
const FORMAT: &str = "firl-buttons-port/1";
const REGENERATE: &str = "FIRL_REGENERATE_BUTTONS_PORT";
const EPISODES: u64 = 16;
const LAYOUTS: u64 = 2000;
const TOLERANCE: f32 = 1e-5;

#[derive(Serialize, Deserialize)]
struct Fixture {
    format: String,
    task: TaskSpec,
    shaping: Shaping,
    max_steps: usize,
    episodes: Vec<Case>,
    layouts: LayoutStats,
}

#[derive(Serialize, Deserialize)]
struct Case {
    /// The seed of the `RobotEnvs` (one environment) whose first episode this is.
    env_seed: u64,
    /// How the actions were drawn.
    policy: String,
    world: World,
    obs0: Vec<f32>,
    steps: Vec<Step>,
}

#[derive(Serialize, Deserialize)]
struct Step {
    action: [f32; ACTION_LEN],
    /// After the step (as `obs`).
    agent: [f32; 2],
    obs: Vec<f32>,
    /// `Episode::step`'s reward.
    reward: f32,
    /// `RobotEnvs::step`'s (the task's plus the training shaping).
    shaped: f32,
    done: bool,
    terminated: bool,
    truncated: bool,
    success: bool,
}

/// Mean, standard deviation and count of one quantity over the layouts.
#[derive(Serialize, Deserialize, Debug, PartialEq)]
struct Stat {
    mean: f64,
    sd: f64,
    n: usize,
}

impl Stat {
    fn of(xs: &[f64]) -> Stat {
        let n = xs.len();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0);
        Stat {
            mean,
            sd: var.sqrt(),
            n,
        }
    }
}

/// Statistics of `TaskSpec::generate` over seeds `0..LAYOUTS`, the port's sampler is held to
/// (`--check`): the same distribution, not the same draws (ChaCha8 against numpy).
#[derive(Serialize, Deserialize, Debug, PartialEq)]
struct LayoutStats {
    layouts: u64,
    walls: Stat,
    /// Per wall: 1 when horizontal.
    horizontal: Stat,
    /// Per wall: its length.
    wall_length: Stat,
    /// Buttons other than the target.
    others: Stat,
    /// Per other button: 1 when pressed.
    pressed: Stat,
    target_x: Stat,
    target_y: Stat,
    agent_x: Stat,
    agent_y: Stat,
    /// Centre to centre, agent to target.
    agent_target: Stat,
    /// Per layout: the least rim-to-rim gap between two buttons.
    button_gap: Stat,
}

fn layout_stats(spec: &TaskSpec) -> LayoutStats {
    let mut v: [Vec<f64>; 11] = Default::default();
    for seed in 0..LAYOUTS {
        let w = spec.generate(seed).world;
        v[0].push(w.walls.len() as f64);
        for wall in &w.walls {
            let [hx, hy] = wall.half_extents;
            v[1].push((hx > hy) as u8 as f64);
            v[2].push(2.0 * hx.max(hy) as f64);
        }
        v[3].push((w.buttons.len() - 1) as f64);
        for b in &w.buttons[1..] {
            v[4].push(b.pressed as u8 as f64);
        }
        let t = w.buttons[0].pos;
        v[5].push(t[0] as f64);
        v[6].push(t[1] as f64);
        v[7].push(w.agent[0] as f64);
        v[8].push(w.agent[1] as f64);
        v[9].push(((w.agent[0] - t[0]) as f64).hypot((w.agent[1] - t[1]) as f64));
        let mut least = f64::INFINITY;
        for (i, a) in w.buttons.iter().enumerate() {
            for b in &w.buttons[i + 1..] {
                let d = ((a.pos[0] - b.pos[0]) as f64).hypot((a.pos[1] - b.pos[1]) as f64);
                least = least.min(d - 2.0 * firl::robot::world::BUTTON_RADIUS as f64);
            }
        }
        v[10].push(least);
    }
    let s = |k: usize| Stat::of(&v[k]);
    LayoutStats {
        layouts: LAYOUTS,
        walls: s(0),
        horizontal: s(1),
        wall_length: s(2),
        others: s(3),
        pressed: s(4),
        target_x: s(5),
        target_y: s(6),
        agent_x: s(7),
        agent_y: s(8),
        agent_target: s(9),
        button_gap: s(10),
    }
}

fn spec() -> TaskSpec {
    TaskSpec::press_one(Color::Red)
}

/// Plays the first episode of a one-environment `RobotEnvs` seeded `env_seed` to its end,
/// with `act` choosing each action; records every step. A clone of the episode is stepped
/// beside the environments for the task's own reward and the terminal observation (the
/// environments start the next episode at once).
fn play(env_seed: u64, policy: &str, act: &mut dyn FnMut(&Episode, usize) -> [f32; 3]) -> Case {
    let mut envs = RobotEnvs::new(spec(), 1, env_seed, Shaping::default());
    let first = envs.episodes()[0].clone();
    let mut obs0 = vec![0.0; OBS_LEN];
    envs.observe(&mut obs0);
    assert_eq!(obs0, first.observe());
    let mut steps = Vec::new();
    let mut out: Vec<EnvStep> = Vec::new();
    loop {
        let mut mirror = envs.episodes()[0].clone();
        let action = act(&mirror, steps.len());
        let t = mirror.step(&action);
        envs.step(&action, &mut out);
        let s = out[0];
        assert_eq!(s.done, t.done(), "seed {env_seed} step {}", steps.len());
        if !s.done {
            assert_eq!(
                envs.episodes()[0],
                mirror,
                "the mirror steps as the env does"
            );
        }
        steps.push(Step {
            action,
            agent: mirror.world.agent,
            obs: mirror.observe(),
            reward: t.reward,
            shaped: s.reward,
            done: t.done(),
            terminated: t.terminated,
            truncated: t.truncated,
            success: mirror.is_success(),
        });
        if s.done {
            break;
        }
    }
    Case {
        env_seed,
        policy: policy.into(),
        world: first.world,
        obs0,
        steps,
    }
}

/// An action off the box's edges now and then, a press of either sign.
fn random_action(rng: &mut ChaCha8Rng) -> [f32; 3] {
    let press = rng.random_range(0.05..1.0);
    [
        rng.random_range(-1.2..=1.2),
        rng.random_range(-1.2..=1.2),
        if rng.random_bool(0.5) { press } else { -press },
    ]
}

/// Straight at button `k` (sliding along whatever is in the way), pressing once in reach.
fn seek(ep: &Episode, k: usize) -> [f32; 3] {
    let w = &ep.world;
    let (dx, dy) = (
        w.buttons[k].pos[0] - w.agent[0],
        w.buttons[k].pos[1] - w.agent[1],
    );
    let d = dx.hypot(dy).max(1e-6);
    let press = if w.button_in_reach() == Some(k) {
        0.8
    } else {
        -0.8
    };
    [dx / d, dy / d, press]
}

/// Episode `e` of the fixture with freshly drawn actions.
fn generate(e: u64) -> Case {
    let env_seed = 100 + e;
    let mut rng = ChaCha8Rng::seed_from_u64(7_000 + e);
    let ep = RobotEnvs::new(spec(), 1, env_seed, Shaping::default()).episodes()[0].clone();
    match e % 4 {
        0 => {
            let mut instructor = Instructor::new(&ep, e);
            play(env_seed, "instructor, 1/4 random", &mut |ep, _| {
                if rng.random_bool(0.25) {
                    random_action(&mut rng)
                } else {
                    instructor.act(ep)
                }
            })
        }
        2 => {
            // The first other button not pressed (a wrong press), else the first other (an
            // already pressed one: nothing happens).
            let k = (1..ep.world.buttons.len())
                .find(|&k| !ep.world.buttons[k].pressed)
                .unwrap_or(1);
            play(
                env_seed,
                "seeker of a wrong button, 1/5 random",
                &mut |ep, _| {
                    if rng.random_bool(0.2) {
                        random_action(&mut rng)
                    } else {
                        seek(ep, k)
                    }
                },
            )
        }
        3 => {
            // Long runs of one command push into walls and buttons and slide along them.
            let mut v = [0.0, 0.0];
            play(env_seed, "held commands", &mut |_, t| {
                if t % 15 == 0 || rng.random_bool(0.1) {
                    v = [rng.random_range(-1.5..1.5), rng.random_range(-1.5..1.5)];
                }
                let press = if rng.random_bool(0.05) { 0.5 } else { -0.5 };
                [v[0], v[1], press]
            })
        }
        _ => play(env_seed, "random", &mut |_, _| random_action(&mut rng)),
    }
}

fn close(what: &str, a: &[f32], b: &[f32]) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= TOLERANCE,
            "{what}[{k}]: {x} now, {y} in the fixture"
        );
    }
}

/// The fixture must exercise every rule the port has to follow.
fn check_coverage(episodes: &[Case]) {
    let steps = || episodes.iter().flat_map(|c| &c.steps);
    let successes = steps().filter(|s| s.success).count();
    let wrong = steps().filter(|s| s.reward < 0.0).count();
    let truncated = steps().filter(|s| s.truncated).count();
    // Shaping charges: a step whose shaped reward is off the task reward by exactly a charge
    // is hard to tell apart from progress, so count presses instead.
    let presses = steps().filter(|s| s.action[2] > 0.0).count();
    assert!(successes >= 3, "{successes} successes");
    assert!(wrong >= 1, "{wrong} wrong presses");
    assert!(truncated >= 1, "{truncated} truncations");
    assert!(presses >= 50, "{presses} presses");
}

#[test]
fn buttons_world_matches_its_port_fixture() {
    let spec = spec();
    assert!(matches!(
        spec.kind,
        TaskKind::PressOne {
            target: Color::Red,
            ..
        }
    ));
    if std::env::var_os(REGENERATE).is_some() {
        let episodes: Vec<Case> = (0..EPISODES).map(generate).collect();
        check_coverage(&episodes);
        let fixture = Fixture {
            format: FORMAT.into(),
            max_steps: spec.max_steps(),
            task: spec.clone(),
            shaping: Shaping::default(),
            episodes,
            layouts: layout_stats(&spec),
        };
        std::fs::write(FIXTURE, serde_json::to_string(&fixture).unwrap() + "\n").unwrap();
        eprintln!("wrote {FIXTURE}");
        return;
    }
    let text = std::fs::read_to_string(FIXTURE).expect("fixture present");
    let fixture: Fixture = serde_json::from_str(&text).expect("fixture parses");
    assert_eq!(fixture.format, FORMAT);
    let stale = format!(
        "regenerate with {REGENERATE}=1 (see this file's doc), then rerun the port's --check"
    );
    assert_eq!(fixture.task, spec, "{stale}");
    assert_eq!(fixture.shaping, Shaping::default(), "{stale}");
    assert_eq!(fixture.max_steps, spec.max_steps(), "{stale}");
    assert_eq!(fixture.episodes.len() as u64, EPISODES);
    check_coverage(&fixture.episodes);
    for case in &fixture.episodes {
        // Past the recorded end (a world that no longer ends there): standing still.
        let replay = play(case.env_seed, &case.policy, &mut |_, k| {
            case.steps.get(k).map_or([0.0, 0.0, -1.0], |s| s.action)
        });
        let id = format!("env seed {}", case.env_seed);
        assert_eq!(replay.world, case.world, "{id}: layout; {stale}");
        close(&format!("{id}: obs0"), &replay.obs0, &case.obs0);
        assert_eq!(
            replay.steps.len(),
            case.steps.len(),
            "{id}: episode length; {stale}"
        );
        for (k, (now, then)) in replay.steps.iter().zip(&case.steps).enumerate() {
            let at = format!("{id} step {k}");
            close(&format!("{at}: agent"), &now.agent, &then.agent);
            close(&format!("{at}: obs"), &now.obs, &then.obs);
            close(&format!("{at}: reward"), &[now.reward], &[then.reward]);
            close(&format!("{at}: shaped"), &[now.shaped], &[then.shaped]);
            assert_eq!(
                (now.done, now.terminated, now.truncated, now.success),
                (then.done, then.terminated, then.truncated, then.success),
                "{at}: done, terminated, truncated, success; {stale}"
            );
        }
    }
    assert_eq!(layout_stats(&spec), fixture.layouts, "{stale}");
}
