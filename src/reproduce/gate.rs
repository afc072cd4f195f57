//! `firl gate-check`: does the quality gate separate a complete pool from one that lacks a
//! stage's skill, on demonstrations it was not tuned on? Each demonstration is a shortest
//! path of the instructor with ties broken at random (`instructor::plan_with_ties`: a person
//! who takes any of several equally short paths), on a random door order of 3 or 4 doors. Each
//! is fitted against the complete pool and against every pool missing one of its doors'
//! skills; every fit's report is judged by the default gate and its controller played on
//! held-out episodes, so the table shows both what the gate said and what the controller did.

use crate::demo::record_episode;
use crate::env::instructor::plan_with_ties;
use crate::env::{Color, TaskSpec};
use crate::learn::eval::evaluate;
use crate::learn::firl::agent::fit_model;
use crate::learn::firl::{FirlAgent, FirlOptions, GateThresholds, Selection};
use crate::policy::Skill;
use crate::world::Grid;
use anyhow::{Context, Result};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::fmt::Write;

#[derive(Clone, Debug)]
pub struct GateCheckConfig {
    pub doors: Vec<usize>,
    /// Demonstrations per door count.
    pub demos: usize,
    /// Held-out episodes each fitted controller plays.
    pub episodes: usize,
    pub seed: u64,
}

/// One fit: a demonstration against a pool.
#[derive(Clone, Debug, Serialize)]
pub struct GateCase {
    pub doors: usize,
    pub order: String,
    pub demo_seed: u64,
    /// `complete`, or `without <colour>`.
    pub pool: String,
    pub steps: u32,
    /// Fraction of steps some skill matches, and the controller's agreement.
    pub coverage: f64,
    pub agreement: f64,
    /// The worst stage: its best skill's match fraction and evidence (nats per step).
    pub worst_stage_matched: f64,
    pub worst_stage_evidence: f64,
    pub passed: bool,
    /// Which of the gate's checks refused it (`evidence`, `coverage`, `decisive`).
    pub refused_by: Vec<&'static str>,
    /// Held-out success of the fitted controller.
    pub success: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct GateCheck {
    pub cases: Vec<GateCase>,
    pub gate: GateThresholds,
}

impl GateCheck {
    fn of(&self, complete: bool) -> impl Iterator<Item = &GateCase> {
        self.cases
            .iter()
            .filter(move |c| (c.pool == "complete") == complete)
    }

    /// Complete-pool fits the gate passed, and gap fits it refused: `(passed, of, refused, of)`.
    pub fn counts(&self) -> (usize, usize, usize, usize) {
        (
            self.of(true).filter(|c| c.passed).count(),
            self.of(true).count(),
            self.of(false).filter(|c| !c.passed).count(),
            self.of(false).count(),
        )
    }

    /// The table and its summary lines, as printed.
    pub fn render(&self) -> String {
        let mut out = String::from(
            "| doors | order | demo seed | pool | steps | covered | agreement | worst stage matched | worst stage evidence | gate | held-out success |\n|---:|---|---:|---|---:|---:|---:|---:|---:|---|---:|\n",
        );
        for c in &self.cases {
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {} | {:.1}% | {:.1}% | {:.0}% | {:.2} | {} | {:.1}% |",
                c.doors,
                c.order,
                c.demo_seed,
                c.pool,
                c.steps,
                100.0 * c.coverage,
                100.0 * c.agreement,
                100.0 * c.worst_stage_matched,
                c.worst_stage_evidence,
                if c.passed {
                    "pass".to_string()
                } else {
                    format!("refuse ({})", c.refused_by.join(", "))
                },
                100.0 * c.success
            );
        }
        let range = |complete: bool, f: fn(&GateCase) -> f64| {
            let v: Vec<f64> = self.of(complete).map(f).collect();
            let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (lo, hi)
        };
        let (ce, ge) = (
            range(true, |c| c.worst_stage_evidence),
            range(false, |c| c.worst_stage_evidence),
        );
        let (cm, gm) = (
            range(true, |c| c.worst_stage_matched),
            range(false, |c| c.worst_stage_matched),
        );
        let (cs, gs) = (range(true, |c| c.success), range(false, |c| c.success));
        let (passed, complete, refused, gaps) = self.counts();
        let _ = writeln!(
            out,
            "\nworst-stage argmax match: complete pools {:.0}–{:.0}%, pools with a gap {:.0}–{:.0}%",
            100.0 * cm.0,
            100.0 * cm.1,
            100.0 * gm.0,
            100.0 * gm.1
        );
        let _ = writeln!(
            out,
            "worst-stage evidence (nats/step): complete pools {:.2} to {:.2}, pools with a gap {:.2} to {:.2} (gate threshold {:.2})",
            ce.0, ce.1, ge.0, ge.1, self.gate.min_stage_evidence
        );
        let _ = writeln!(
            out,
            "held-out success: complete pools {:.1}–{:.1}%, pools with a gap {:.1}–{:.1}%",
            100.0 * cs.0,
            100.0 * cs.1,
            100.0 * gs.0,
            100.0 * gs.1
        );
        let _ = writeln!(
            out,
            "gate: passed {passed} of {complete} complete-pool fits, refused {refused} of {gaps} fits with a gap"
        );
        out
    }
}

/// Which check a gate reason comes from (`FitQuality::judge` words them).
fn reason_kind(reason: &str) -> &'static str {
    if reason.contains("explained by no skill") {
        "evidence"
    } else if reason.contains("matched by some skill") {
        "coverage"
    } else {
        "decisive"
    }
}

/// Runs the check with `pool` (one skill per colour, in `Color::ALL` order).
pub fn gate_check(pool: &[Skill], cfg: &GateCheckConfig) -> Result<GateCheck> {
    anyhow::ensure!(pool.len() == Color::ALL.len(), "one skill per colour");
    let opts = FirlOptions::default();
    let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut cases = Vec::new();
    for &doors in &cfg.doors {
        let mut recorded = 0;
        let mut attempt = 0u64;
        while recorded < cfg.demos {
            attempt += 1;
            anyhow::ensure!(
                attempt < 100 * cfg.demos as u64 + 100,
                "the instructor solved almost no {doors}-door layouts"
            );
            let mut colors = Color::ALL.to_vec();
            colors.shuffle(&mut rng);
            let order: Vec<Color> = colors[..doors].to_vec();
            let spec = TaskSpec::open_doors(order.clone());
            let demo_seed = cfg.seed * 1_000_003 + 7919 * doors as u64 + attempt;
            let episode = spec.generate(demo_seed);
            let Some(actions) = plan_with_ties(&episode, demo_seed) else {
                continue;
            };
            if episode.max_steps().is_some_and(|m| actions.len() > m) {
                continue;
            }
            let demo = record_episode::<Grid>(episode, demo_seed, &actions);
            if !demo.success {
                continue;
            }
            recorded += 1;
            let order_text = order.iter().map(|c| c.name()).collect::<Vec<_>>().join(",");
            let mut pools: Vec<(String, Vec<&Skill>)> =
                vec![("complete".into(), pool.iter().collect())];
            for c in &order {
                pools.push((
                    format!("without {}", c.name()),
                    pool.iter()
                        .enumerate()
                        .filter(|(i, _)| *i != c.index())
                        .map(|(_, s)| s)
                        .collect(),
                ));
            }
            for (name, skills) in pools {
                let mut model = fit_model(&skills, &[demo.steps.as_slice()], &opts)
                    .with_context(|| format!("fitting {order_text} seed {demo_seed}, {name}"))?;
                model.quality.judge(&opts.fit.gate, false);
                let q = &model.quality;
                let worst = q
                    .stages
                    .iter()
                    .min_by(|a, b| a.evidence.total_cmp(&b.evidence))
                    .context("a demonstration has at least one stage")?;
                let mut agent = FirlAgent::new(skills, &model, Selection::Greedy, cfg.seed);
                let eval = evaluate(&mut agent, &spec, cfg.episodes, 1_000_000 + demo_seed);
                cases.push(GateCase {
                    doors,
                    order: order_text.clone(),
                    demo_seed,
                    pool: name,
                    steps: q.overall.steps,
                    coverage: f64::from(q.overall.covered) / f64::from(q.overall.steps.max(1)),
                    agreement: q.overall.agreement,
                    worst_stage_matched: worst.matched,
                    worst_stage_evidence: worst.evidence,
                    passed: q.gate.passed,
                    refused_by: q.gate.reasons.iter().map(|r| reason_kind(r)).collect(),
                    success: eval.success_rate,
                });
            }
        }
    }
    Ok(GateCheck {
        cases,
        gate: opts.fit.gate,
    })
}
