//! Generalised advantage estimation (Schulman et al. 2016), once for every PPO here.

/// Advantages and value targets of a rollout of `n` environments × `t_len` steps, stored
/// time-major (step `t` of environment `k` at `t * n + k`): `values` holds `t_len + 1` rows
/// (the last bootstraps the next state), `ended[i]` cuts the trace after step `i` (a step
/// limit counts as an end: the observations carry no clock). Returns `(advantages, returns)`
/// with `returns = advantages + values`.
pub fn gae(
    rewards: &[f32],
    values: &[f32],
    ended: &[bool],
    n: usize,
    t_len: usize,
    gamma: f32,
    lambda: f32,
) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(rewards.len(), n * t_len);
    assert_eq!(ended.len(), n * t_len);
    assert_eq!(values.len(), n * (t_len + 1));
    let mut adv = vec![0f32; n * t_len];
    for k in 0..n {
        let mut gae = 0.0;
        for t in (0..t_len).rev() {
            let i = t * n + k;
            let nonterminal = if ended[i] { 0.0 } else { 1.0 };
            let delta = rewards[i] + gamma * values[i + n] * nonterminal - values[i];
            gae = delta + gamma * lambda * nonterminal * gae;
            adv[i] = gae;
        }
    }
    let returns = adv.iter().zip(values).map(|(a, v)| a + v).collect();
    (adv, returns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_step_traces_and_cuts() {
        // Two envs, two steps; env 1 ends after its first step.
        let rewards = [1.0, 0.0, 0.0, 2.0];
        let values = [0.5, 0.25, 0.5, 0.5, 1.0, 1.0];
        let ended = [false, true, false, false];
        let (adv, ret) = gae(&rewards, &values, &ended, 2, 2, 0.9, 0.5);
        // Step 1: δ = r + γ·v' − v; step 0 adds γλ·A1 unless the trace was cut.
        let a1 = [0.0 + 0.9 * 1.0 - 0.5, 2.0 + 0.9 * 1.0 - 0.5];
        let a0 = [
            1.0 + 0.9 * 0.5 - 0.5 + 0.9 * 0.5 * a1[0],
            0.0 - 0.25, // ended: no bootstrap, no trace
        ];
        assert_eq!(adv, [a0[0], a0[1], a1[0], a1[1]]);
        assert_eq!(ret, [a0[0] + 0.5, a0[1] + 0.25, a1[0] + 0.5, a1[1] + 0.5]);
    }
}
