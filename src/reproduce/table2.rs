//! Table 2: FIRL from one demonstration with each pool beside the baselines (flat PPO,
//! APEX-DQN, behaviour cloning) and the instructor's optimum, and the learning curves of the
//! baselines (the paper's Figure 4).

use super::*;

/// Per-seed results of one method in Table 2.
struct MethodRuns {
    name: String,
    demos: String,
    env_steps: String,
    evals: Vec<EvalResult>,
    /// Greedy success over env steps, averaged over seeds (learning methods only).
    curve: Vec<(f64, f64)>,
}

fn average_curves(curves: &[Vec<(f64, f64)>]) -> Vec<(f64, f64)> {
    let len = curves.iter().map(Vec::len).min().unwrap_or(0);
    (0..len)
        .map(|i| {
            let x = curves[0][i].0;
            let y = curves.iter().map(|c| c[i].1).sum::<f64>() / curves.len() as f64;
            (x, y)
        })
        .collect()
}

/// `(env steps, greedy success)` of the points that had a periodic greedy evaluation.
fn greedy_curve<'a>(
    points: impl Iterator<Item = (u64, Option<&'a EvalResult>)>,
) -> Vec<(f64, f64)> {
    points
        .filter_map(|(steps, g)| g.map(|g| (steps as f64, g.success_rate)))
        .collect()
}

fn ppo_baseline(cfg: &ReproduceConfig, spec: &TaskSpec) -> MethodRuns {
    let (mut evals, mut curves) = (Vec::new(), Vec::new());
    for seed in 0..cfg.seeds as u64 {
        let ppo = PpoConfig {
            total_steps: cfg.ppo_steps,
            seed,
            keep_best: false,
            eval_every: (cfg.ppo_steps / 10).max(1),
            eval_episodes: if cfg.quick { 20 } else { 100 },
            ..PpoConfig::default()
        };
        let out = ppo::train(&[(0, spec.clone())], spec, &ppo, &mut |_| {});
        let device = burn::prelude::Device::flex();
        let mut agent = GreedyActor {
            net: &out.actor,
            device: &device,
            spec: ppo::observation_spec(&ppo),
        };
        evals.push(evaluate(
            &mut agent,
            spec,
            cfg.episodes,
            held_out_seed(seed),
        ));
        curves.push(greedy_curve(
            out.curve.iter().map(|p| (p.env_steps, p.greedy.as_ref())),
        ));
    }
    MethodRuns {
        name: "PPO (flat, 147-dim obs)".into(),
        demos: "0".into(),
        env_steps: cfg.ppo_steps.to_string(),
        evals,
        curve: average_curves(&curves),
    }
}

fn apex_baseline(cfg: &ReproduceConfig, spec: &TaskSpec) -> MethodRuns {
    let (mut evals, mut curves) = (Vec::new(), Vec::new());
    let mut used = 0;
    for seed in 0..cfg.seeds as u64 {
        let apex_cfg = ApexConfig {
            total_steps: cfg.apex_steps,
            seed,
            eval_every: (cfg.apex_steps / 10).max(1),
            eval_episodes: if cfg.quick { 20 } else { 100 },
            learning_starts: if cfg.quick { 2_000 } else { 10_000 },
            ..ApexConfig::default()
        };
        let out = apex::train(
            spec,
            &apex_cfg,
            crate::learn::ppo::PERIODIC_EVAL_SEED,
            &mut |_| {},
        );
        used = out.env_steps;
        let mut agent = out.greedy_policy();
        evals.push(evaluate(
            &mut agent,
            spec,
            cfg.episodes,
            held_out_seed(seed),
        ));
        curves.push(greedy_curve(
            out.curve.iter().map(|p| (p.env_steps, p.greedy.as_ref())),
        ));
    }
    MethodRuns {
        name: "APEX-DQN (4 actors, dueling, 3-step double Q, PER)".into(),
        demos: "0".into(),
        env_steps: used.to_string(),
        evals,
        curve: average_curves(&curves),
    }
}

fn bc_baseline(cfg: &ReproduceConfig, spec: &TaskSpec) -> MethodRuns {
    let evals = (0..cfg.seeds as u64)
        .map(|seed| {
            let demos = demos_for(spec, cfg.bc_demos, seed);
            let out = train_bc(
                &demos,
                &BcConfig {
                    seed,
                    ..BcConfig::default()
                },
            );
            let device = burn::prelude::Device::flex();
            let mut agent = GreedyActor {
                net: &out.policy,
                device: &device,
                spec: crate::policy::skill::ObservationSpec::minigrid(),
            };
            evaluate(&mut agent, spec, cfg.episodes, held_out_seed(seed))
        })
        .collect();
    MethodRuns {
        name: "BC (full obs, cross-entropy)".into(),
        demos: cfg.bc_demos.to_string(),
        env_steps: "0".into(),
        evals,
        curve: Vec::new(),
    }
}

fn method_row(m: &MethodRuns, optimum: &[f64]) -> Vec<String> {
    let evals: Vec<&EvalResult> = m.evals.iter().collect();
    [
        vec![m.name.clone(), m.demos.clone(), m.env_steps.clone()],
        outcome_cells(&evals, optimum),
    ]
    .concat()
}

/// How Table 2 names a pool: by what its skills read after the image.
fn pool_name(pool: &[Skill]) -> &'static str {
    let kinds: Vec<MemoryInputs> = pool
        .iter()
        .map(|s| s.package.meta.observation.memory())
        .collect();
    match kinds.as_slice() {
        [first, rest @ ..] if rest.iter().all(|k| k == first) => match first {
            MemoryInputs::None => "memoryless skills",
            MemoryInputs::Doors => "door-memory skills",
            MemoryInputs::DoorsAndUnseen => "door-memory + unseen-cell skills",
        },
        _ => "skills of mixed memory",
    }
}

/// Table 2; `compare` holds more pools whose FIRL(O+R) rows follow the main one.
pub fn table2(cfg: &ReproduceConfig, pool: &[Skill], compare: &[Vec<Skill>]) -> Result<Table> {
    let spec = paper_task();
    let mut t = Table::new(
        "Table 2: 3-door task (red → blue → yellow, 9×9, 28 steps)",
        &[
            "method",
            "demos",
            "env steps",
            "avg reward ± std",
            "success % ± std",
            "optimum %",
            "of optimum %",
        ],
    );
    let optimum_per_seed: Vec<f64> = (0..cfg.seeds as u64)
        .map(|s| optimum(&spec, cfg.episodes, s))
        .collect();
    let mut gated = Vec::new();
    let mut firl = |pool: &[Skill]| -> Result<MethodRuns> {
        let runs = firl_seeds(cfg, pool, &spec, &FirlOptions::default(), 1)?;
        gated.extend(runs.iter().map(|(r, _)| r.clone()));
        Ok(MethodRuns {
            name: format!("FIRL(O+R) ({})", pool_name(pool)),
            demos: "1".into(),
            env_steps: "0".into(),
            evals: runs.iter().map(|(r, _)| r.eval.clone()).collect(),
            curve: Vec::new(),
        })
    };
    let mut methods = vec![firl(pool)?];
    for other in compare {
        methods.push(firl(other)?);
    }
    t.notes.push(gate_note(gated.iter()));
    methods.extend([
        ppo_baseline(cfg, &spec),
        apex_baseline(cfg, &spec),
        bc_baseline(cfg, &spec),
    ]);
    for m in &methods {
        t.row(method_row(m, &optimum_per_seed));
    }
    let ones = vec![1.0; optimum_per_seed.len()];
    let instructor_success = mean_std(&optimum_per_seed).0;
    t.row(vec![
        "instructor (exact BFS, full state)".into(),
        "–".into(),
        "–".into(),
        "–".into(),
        format!("{:.1}", 100.0 * instructor_success),
        format!("{:.1}", 100.0 * instructor_success),
        format!("{:.1}", 100.0 * mean_std(&ones).0),
    ]);
    t.notes.push(format!(
        "{} seeds × {} held-out episodes. avg reward is the episode return (+1 per door opened in order, −1 for a wrong door) averaged per seed, then mean ± std over seeds. \
         Optimum: the instructor's success on the same episodes (some layouts cannot be solved within 28 steps). \
         FIRL uses 0 environment steps: its controller is fitted from the demonstration alone (the skills were trained beforehand on OpenOneDoor).",
        cfg.seeds, cfg.episodes
    ));
    let series: Vec<plots::Series> = methods
        .iter()
        .filter(|m| !m.curve.is_empty())
        .map(|m| plots::Series {
            name: m.name.clone(),
            points: m.curve.clone(),
        })
        .collect();
    let level =
        |m: &MethodRuns| mean_std(&m.evals.iter().map(|e| e.success_rate).collect::<Vec<_>>()).0;
    plots::line_chart(
        &cfg.out.join("learning_curves.png"),
        "3-door task: greedy success vs environment steps",
        "success rate",
        &series,
        &[
            ("FIRL(O+R), 1 demo, 0 steps".to_string(), level(&methods[0])),
            (
                format!("BC, {} demos", cfg.bc_demos),
                level(methods.last().expect("BC is the last method")),
            ),
            ("instructor optimum".into(), instructor_success),
        ],
    )?;
    let mut curves = Table::new(
        "Learning curves (greedy success, mean over seeds)",
        &["method", "env steps", "success"],
    );
    for m in &methods {
        for (x, y) in &m.curve {
            curves.row(vec![m.name.clone(), format!("{x:.0}"), format!("{y:.4}")]);
        }
    }
    curves.save_csv(&cfg.out, "learning_curves")?;
    Ok(t)
}
