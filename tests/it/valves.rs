//! The valves world (`firl::valves`): FIRL's default continuous match rule (automatic ε, no
//! tuning) on a world unlike the buttons world, with a bang-bang instructor that is no skill.

use firl::env::Color;
use firl::learn::valves::firl::{
    DEMO_SEED, demonstration, describe_stages, describe_steps, evaluate_firl, fit_default,
};
use firl::learn::valves::skills::{EVAL_SEED, evaluate_skill, load_pool, load_skills, pool_dir};
use firl::policy::Skill;
use firl::valves::{TaskSpec, VALVES, instructor};

const EPISODES: usize = 200;

fn order() -> Vec<Color> {
    vec![Color::Red, Color::Green, Color::Blue]
}

#[test]
fn instructor_solves_its_tasks() {
    let spec = TaskSpec::turn_valves(order());
    let rate = instructor::success_rate(&spec, 1000, EVAL_SEED);
    println!(
        "instructor on 3 valves: {:.1}% of 1000 layouts",
        100.0 * rate
    );
    assert!(rate >= 0.95, "{rate}");
}

#[test]
fn committed_skills_solve_their_valve() {
    let pool = load_pool(&pool_dir()).unwrap();
    for (skill, color) in pool.iter().zip(VALVES) {
        let eval = evaluate_skill(skill, &TaskSpec::turn_one(color), EPISODES, EVAL_SEED);
        println!("{}: {eval:?}", skill.name());
        assert!(eval.success_rate >= 0.95, "{}: {eval:?}", skill.name());
    }
}

/// The three default fits: (demo seed, FIRL's success, whether the gate passed).
fn default_fits(spec: &TaskSpec, instructor: f64) -> Vec<(u64, f64, bool)> {
    let skills = load_pool(&pool_dir()).unwrap();
    let pool: Vec<&Skill> = skills.iter().collect();
    (0..3)
        .map(|k| {
            let seed = DEMO_SEED + k;
            let steps = demonstration(spec, seed).unwrap();
            print!("{}", describe_stages(&pool, &steps).unwrap());
            let model = fit_default(&pool, &steps).unwrap();
            let q = &model.quality;
            let eval = evaluate_firl(&pool, &model, spec, EPISODES, EVAL_SEED);
            println!(
                "demo seed {seed} ({} steps): ε {:.4} ({}), gate {:?}; FIRL {:.1}% vs instructor {:.1}% (ratio {:.3}); {eval:?}",
                steps.len(),
                q.epsilon,
                q.epsilon_rule,
                q.gate,
                100.0 * eval.success_rate,
                100.0 * instructor,
                eval.success_rate / instructor
            );
            (seed, eval.success_rate, q.gate.passed)
        })
        .collect()
}

/// The requirement: every default fit passes the gate and reaches 90% of the
/// instructor (the service's default loss `L'` and automatic ε; `src/valves/mod.rs` has the
/// figures, and those of the return-to-go loss, which the rule serves worse here).
#[test]
fn default_fits_reach_the_instructor() {
    let spec = TaskSpec::turn_valves(order());
    let instructor = instructor::success_rate(&spec, EPISODES, EVAL_SEED);
    for (seed, success, passed) in default_fits(&spec, instructor) {
        assert!(passed, "seed {seed}: the gate refused the fit");
        assert!(
            success >= 0.9 * instructor,
            "seed {seed}: FIRL {success} vs instructor {instructor}"
        );
    }
}

/// What holds today: a default fit the gate passes reaches 90% of the instructor (the gate
/// refuses the one that fails), and at least one does.
#[test]
fn default_fits_the_gate_passes_reach_the_instructor() {
    let spec = TaskSpec::turn_valves(order());
    let instructor = instructor::success_rate(&spec, EPISODES, EVAL_SEED);
    println!(
        "instructor: {:.1}% of {EPISODES} held-out episodes",
        100.0 * instructor
    );
    let fits = default_fits(&spec, instructor);
    for &(seed, success, passed) in &fits {
        assert!(
            !passed || success >= 0.9 * instructor,
            "seed {seed}: the gate passed a fit with {success} (instructor {instructor})"
        );
    }
    assert!(fits.iter().any(|f| f.2));
}

#[test]
fn a_pool_without_the_middle_skill_is_refused() {
    let spec = TaskSpec::turn_valves(order());
    let skills = load_skills(&pool_dir(), &[Color::Red, Color::Blue, Color::Yellow]).unwrap();
    let pool: Vec<&Skill> = skills.iter().collect();
    for k in 0..3 {
        let steps = demonstration(&spec, DEMO_SEED + k).unwrap();
        let model = fit_default(&pool, &steps).unwrap();
        println!(
            "without turn-green, demo seed {}: ε {:.4}; gate {:?}",
            DEMO_SEED + k,
            model.quality.epsilon,
            model.quality.gate
        );
        assert!(!model.quality.gate.passed);
    }
}

/// Regenerates `skills/valves/` (run in release: `cargo test --release --test firl
/// valves::regenerate_valve_skills -- --ignored`).
#[test]
#[ignore]
fn regenerate_valve_skills() {
    let started = std::time::Instant::now();
    for r in firl::learn::valves::skills::write_pool(&target_pool_dir()).unwrap() {
        println!("{r:?}");
    }
    println!("{:.1} s", started.elapsed().as_secs_f64());
}

/// A fresh training run gives the committed packages byte for byte.
#[test]
#[ignore]
fn committed_valve_skills_are_reproduced_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    firl::learn::valves::skills::write_pool(dir.path()).unwrap();
    for color in VALVES {
        for file in [
            "skill.json",
            "network.json",
            "weights.safetensors",
            "valves.json",
        ] {
            let fresh = std::fs::read(dir.path().join(color.name()).join(file)).unwrap();
            let committed = std::fs::read(pool_dir().join(color.name()).join(file)).unwrap();
            assert!(fresh == committed, "{color}/{file} differs");
        }
    }
}

/// The pool folder: `skills/valves`, or `VALVES_POOL` (diagnostics).
fn target_pool_dir() -> std::path::PathBuf {
    std::env::var_os("VALVES_POOL").map_or_else(pool_dir, Into::into)
}

/// Diagnostics: the default rule (or the graded indicator at `VALVES_EPSILON`) over 30
/// demonstration seeds, and the step-by-step match table of `VALVES_SEED` (default 1001).
#[test]
#[ignore]
fn survey_default_rule() {
    use firl::learn::firl::{MatchKernel, fit_model};
    let spec = TaskSpec::turn_valves(order());
    let skills = load_pool(&target_pool_dir()).unwrap();
    let pool: Vec<&Skill> = skills.iter().collect();
    let mut opts = firl::learn::valves::firl::options();
    if std::env::var("VALVES_LOSS").is_ok_and(|l| l == "return-to-go") {
        opts.weighting = firl::learn::firl::StepWeighting::ReturnToGo { gamma: 0.9 };
    }
    if let Some(e) = std::env::var("VALVES_EPSILON")
        .ok()
        .and_then(|s| s.parse().ok())
    {
        opts.fit.action_epsilon = Some(e);
        opts.fit.action_match = Some(MatchKernel::Graded);
    }
    let instructor = instructor::success_rate(&spec, EPISODES, EVAL_SEED);
    let (mut passed, mut reached) = (0, 0);
    let n = 30;
    for k in 0..n {
        let seed = DEMO_SEED + k;
        let steps = demonstration(&spec, seed).unwrap();
        let mut model = fit_model(&pool, &[&steps[..]], &opts).unwrap();
        model.quality.judge(&opts.fit.gate, false);
        let eval = evaluate_firl(&pool, &model, &spec, EPISODES, EVAL_SEED);
        passed += model.quality.gate.passed as usize;
        reached += (eval.success_rate >= 0.9 * instructor) as usize;
        let reasons: Vec<String> = model
            .quality
            .gate
            .reasons
            .iter()
            .map(|r| r.chars().take(70).collect())
            .collect();
        println!(
            "seed {seed}: {} steps, agreement {:.1}%, ε {:.3}, gate {} {reasons:?}, FIRL {:.1}% (instructor {:.1}%), wrong {} timeouts {}",
            steps.len(),
            100.0 * model.quality.overall.agreement,
            model.quality.epsilon,
            model.quality.gate.passed,
            100.0 * eval.success_rate,
            100.0 * instructor,
            eval.wrong_valves,
            eval.timeouts
        );
    }
    println!("{passed}/{n} gates passed, {reached}/{n} fits reach 90% of the instructor");
    let seed = std::env::var("VALVES_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(DEMO_SEED + 1);
    let steps = demonstration(&spec, seed).unwrap();
    print!("{}", describe_stages(&pool, &steps).unwrap());
    print!("{}", describe_steps(&pool, &steps).unwrap());
}
