//! Automatic observation minimization (the paper's future work): pick a small subset of the
//! demonstrations' named features on which "which skill to run" is a consistent function.
//!
//! Each step is labelled with the skills that match the demonstrator at its *decisive* step:
//! the next step of the same demonstration that earned a positive reward (the step itself when
//! no reward follows). Steps that agree on the chosen features form a group; a group costs the
//! steps that its best single skill does not explain (conflicts). The search is greedy: start
//! from no features and add the one that lowers `conflicts + groups` most, where counting the
//! groups is an Occam penalty (a feature that makes every step unique, like the step counter,
//! explains everything and generalises to nothing). Ties go to fewer groups, then to the lower
//! feature index. It stops when no feature lowers the cost or `max_features` are chosen (the
//! first feature is always taken).

use super::matching::MatchTable;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FeatureSelection {
    pub indices: Vec<usize>,
    pub names: Vec<String>,
    /// Steps no single skill explains within their group, with the chosen features.
    pub conflicts: usize,
    /// Distinct value combinations of the chosen features in the demonstrations.
    pub groups: usize,
}

/// For each step, the step whose matches label it (see the module docs). `demo_lengths`
/// splits the concatenated `rewards` into demonstrations.
pub fn decisive_steps(rewards: &[f32], demo_lengths: &[usize]) -> Vec<usize> {
    let mut out = Vec::with_capacity(rewards.len());
    let mut start = 0;
    for &len in demo_lengths {
        let end = start + len;
        let mut next = None;
        let mut local = vec![0; len];
        for t in (start..end).rev() {
            if rewards[t] > 0.0 {
                next = Some(t);
            }
            local[t - start] = next.unwrap_or(t);
        }
        out.extend(local);
        start = end;
    }
    out
}

fn cost(
    features: &[Vec<f32>],
    chosen: &[usize],
    labels: &[Vec<usize>],
    skills: usize,
) -> (usize, usize) {
    let mut groups: HashMap<Vec<u32>, Vec<usize>> = HashMap::new();
    for (t, row) in features.iter().enumerate() {
        let key = chosen.iter().map(|&f| row[f].to_bits()).collect();
        groups.entry(key).or_default().push(t);
    }
    let mut conflicts = 0;
    for steps in groups.values() {
        let mut per_skill = vec![0usize; skills];
        let mut explainable = 0;
        for &t in steps {
            if !labels[t].is_empty() {
                explainable += 1;
            }
            for &i in &labels[t] {
                per_skill[i] += 1;
            }
        }
        conflicts += explainable - per_skill.iter().copied().max().unwrap_or(0);
    }
    (conflicts, groups.len())
}

/// Greedy feature selection; `features[t]` is step `t`'s named feature vector.
pub fn select_features(
    features: &[Vec<f32>],
    names: &[String],
    matches: &MatchTable,
    decisive: &[usize],
    max_features: usize,
) -> FeatureSelection {
    let labels: Vec<Vec<usize>> = decisive
        .iter()
        .map(|&d| {
            (0..matches.skills)
                .filter(|&i| matches.is_match(d, i))
                .collect()
        })
        .collect();
    let n_features = features.first().map_or(0, Vec::len);
    let mut chosen: Vec<usize> = Vec::new();
    let (mut conflicts, mut groups) = cost(features, &chosen, &labels, matches.skills);
    while chosen.len() < max_features {
        let best = (0..n_features)
            .filter(|f| !chosen.contains(f))
            .map(|f| {
                let mut with = chosen.clone();
                with.push(f);
                let (c, g) = cost(features, &with, &labels, matches.skills);
                (c + g, g, f, c)
            })
            .min();
        match best {
            // The first feature is always taken: a controller needs an input, and when a
            // single skill explains every step the cheapest feature is as good as any.
            Some((total, g, f, c)) if total < conflicts + groups || chosen.is_empty() => {
                chosen.push(f);
                (conflicts, groups) = (c, g);
            }
            _ => break,
        }
    }
    chosen.sort_unstable();
    FeatureSelection {
        names: chosen.iter().map(|&f| names[f].clone()).collect(),
        indices: chosen,
        conflicts,
        groups,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learn::firl::matching::{ActionMatch, SkillAction};

    /// A crafted demonstration of three stages (skills 0, 1, 2) of three steps each. Features:
    /// [flag_a, flag_b, step_counter, constant, noise_flag]. Stage k's last step is rewarded
    /// and only skill k matches there; earlier steps match several skills.
    fn crafted() -> (Vec<Vec<f32>>, Vec<String>, MatchTable, Vec<f32>) {
        let mut features = Vec::new();
        let mut rewards = Vec::new();
        let mut demo = Vec::new();
        let mut skill_cols = vec![Vec::new(), Vec::new(), Vec::new()];
        for stage in 0..3usize {
            for s in 0..3usize {
                let t = stage * 3 + s;
                let (a, b) = (stage >= 1, stage >= 2);
                features.push(vec![
                    a as u8 as f32,
                    b as u8 as f32,
                    t as f32,
                    7.0,
                    (t % 2) as f32,
                ]);
                let decisive = s == 2;
                rewards.push(if decisive { 1.0 } else { 0.0 });
                demo.push(SkillAction::Discrete(if decisive { 5 } else { 2 }));
                for (i, col) in skill_cols.iter_mut().enumerate() {
                    // Everyone walks forward (2); only the stage's own skill toggles (5).
                    let act = if decisive && i != stage {
                        0
                    } else if decisive {
                        5
                    } else {
                        2
                    };
                    col.push(SkillAction::Discrete(act));
                }
            }
        }
        let table = MatchTable::build(&ActionMatch::Discrete, &skill_cols, &demo);
        let names = ["flag_a", "flag_b", "step", "constant", "noise"]
            .map(String::from)
            .to_vec();
        (features, names, table, rewards)
    }

    #[test]
    fn picks_the_two_stage_flags_not_the_step_counter() {
        let (features, names, table, rewards) = crafted();
        let decisive = decisive_steps(&rewards, &[rewards.len()]);
        assert_eq!(decisive, vec![2, 2, 2, 5, 5, 5, 8, 8, 8]);
        let sel = select_features(&features, &names, &table, &decisive, 4);
        assert_eq!(sel.names, vec!["flag_a", "flag_b"]);
        assert_eq!((sel.conflicts, sel.groups), (0, 3));
    }

    #[test]
    fn respects_the_feature_budget() {
        let (features, names, table, rewards) = crafted();
        let decisive = decisive_steps(&rewards, &[rewards.len()]);
        let sel = select_features(&features, &names, &table, &decisive, 1);
        assert_eq!(sel.indices.len(), 1);
        assert!(sel.conflicts > 0);
    }

    #[test]
    fn decisive_steps_stay_inside_each_demonstration() {
        // Two demos: [0, 1] and [0, 0] (no reward: each step is its own decisive step).
        assert_eq!(
            decisive_steps(&[0.0, 1.0, 0.0, 0.0], &[2, 2]),
            vec![1, 1, 2, 3]
        );
    }
}
