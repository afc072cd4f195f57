//! A batch of independent episodes stepped together, with automatic resets, for training.

use super::grid::{Action, Cell, DoorState, OBS_LEN, OBS_MAX};
use super::memory::MemoryInputs;
use super::task::{Episode, TaskSpec};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Scales a MiniGrid observation by the per-channel maxima, as networks expect.
pub fn scale_obs(raw: &[u8], out: &mut [f32]) {
    for (k, (&v, o)) in raw.iter().zip(out.iter_mut()).enumerate() {
        *o = v as f32 / OBS_MAX[k % 3];
    }
}

/// Outcome of one batched step for one environment.
#[derive(Clone, Copy, Debug, Default)]
pub struct VecStep {
    pub reward: f32,
    pub terminated: bool,
    pub truncated: bool,
    /// The step led to a state (whole world and agent) already visited in this episode.
    pub revisit: bool,
    /// Set when the episode ended on this step: its return, length and success.
    pub finished: Option<(f32, usize, bool)>,
}

pub struct VecEnv {
    spec: TaskSpec,
    episodes: Vec<Episode>,
    returns: Vec<f32>,
    /// State keys visited by each running episode (episodes are short, so a list will do);
    /// empty lists unless [`VecEnv::track_revisits`] turned tracking on.
    visited: Vec<Vec<u64>>,
    track_revisits: bool,
    /// Share of new episodes redrawn until the next target door starts out of view.
    hidden_start_share: f64,
    /// What observations carry after the image; each door of a new episode counts as seen
    /// before the start with probability `prior_sighting_share`, and a new episode starts
    /// after views from a few random poses with probability `prior_view_share`.
    memory: MemoryInputs,
    prior_sighting_share: f64,
    prior_view_share: f64,
    seeds: ChaCha8Rng,
    raw: [u8; OBS_LEN],
}

impl VecEnv {
    /// `n` episodes of `spec`; every episode seed is drawn from a stream seeded by `seed`.
    pub fn new(spec: TaskSpec, n: usize, seed: u64) -> VecEnv {
        let mut seeds = ChaCha8Rng::seed_from_u64(seed);
        // Observations are the image alone until `memory_inputs` says otherwise, so the
        // episodes keep no records.
        let episodes: Vec<Episode> = (0..n)
            .map(|_| {
                let mut ep = spec.generate(seeds.random());
                ep.track(MemoryInputs::None);
                ep
            })
            .collect();
        VecEnv {
            spec,
            visited: vec![Vec::new(); episodes.len()],
            episodes,
            returns: vec![0.0; n],
            track_revisits: false,
            hidden_start_share: 0.0,
            memory: MemoryInputs::None,
            prior_sighting_share: 0.0,
            prior_view_share: 0.0,
            seeds,
            raw: [0; OBS_LEN],
        }
    }

    /// Sets [`VecStep::revisit`] from now on (from each running episode's current state).
    /// Off by default: it costs about as much as a step.
    pub fn track_revisits(&mut self) {
        self.track_revisits = true;
        for (seen, ep) in self.visited.iter_mut().zip(&self.episodes) {
            *seen = vec![ep.world.state_key()];
        }
    }

    /// From now on a `share` of new episodes (drawn with the seed stream) are redrawn until
    /// the next target door is out of the agent's view at the start, to train the search for
    /// a door the agent cannot see. Training only; evaluation uses the task as it is.
    pub fn hidden_starts(&mut self, share: f64) {
        self.hidden_start_share = share.clamp(0.0, 1.0);
    }

    /// From now on observations are the image followed by the episode's scaled door memory
    /// (`len() × (147 + 24)`), and each door of a new episode (running ones included) is
    /// marked as seen before the start with probability `prior_sighting_share`: a later stage
    /// of a multi-door task starts with the doors the earlier stages saw. Training only.
    pub fn door_memory(&mut self, prior_sighting_share: f64) {
        self.memory_inputs(MemoryInputs::Doors, prior_sighting_share, 0.0);
    }

    /// From now on observations are the image followed by `memory`'s scaled values, and new
    /// episodes (running ones included) start with prior sightings (each door with
    /// probability `prior_sighting_share`) and, with probability `prior_view_share`, after
    /// the views from 1 to 4 random poses (their cells explored, their doors remembered): a
    /// later stage of a multi-door task starts after the earlier stages' views. Training only.
    pub fn memory_inputs(
        &mut self,
        memory: MemoryInputs,
        prior_sighting_share: f64,
        prior_view_share: f64,
    ) {
        self.memory = memory;
        self.prior_sighting_share = prior_sighting_share.clamp(0.0, 1.0);
        self.prior_view_share = prior_view_share.clamp(0.0, 1.0);
        for ep in &mut self.episodes {
            ep.track(memory);
            add_priors(
                &mut self.seeds,
                self.memory,
                (self.prior_sighting_share, self.prior_view_share),
                ep,
            );
        }
    }

    /// Width of one observation row.
    pub fn obs_len(&self) -> usize {
        OBS_LEN + self.memory.len()
    }

    fn next_episode(&mut self) -> Episode {
        let mut ep = self.spec.generate(self.seeds.random());
        ep.track(self.memory);
        if self.hidden_start_share > 0.0 && self.seeds.random_bool(self.hidden_start_share) {
            // A few draws suffice (about half of the starts have the door out of view); the
            // cap keeps a task whose door is always in view from spinning.
            for _ in 0..64 {
                match ep.order().get(ep.progress()) {
                    Some(&c) if ep.sees_door(c) => {
                        ep = self.spec.generate(self.seeds.random());
                        ep.track(self.memory);
                    }
                    _ => break,
                }
            }
        }
        add_priors(
            &mut self.seeds,
            self.memory,
            (self.prior_sighting_share, self.prior_view_share),
            &mut ep,
        );
        ep
    }

    /// Episodes started from now on follow `spec` (running ones finish as they are).
    pub fn set_spec(&mut self, spec: TaskSpec) {
        self.spec = spec;
    }

    pub fn len(&self) -> usize {
        self.episodes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.episodes.is_empty()
    }

    pub fn episodes(&self) -> &[Episode] {
        &self.episodes
    }

    /// Writes every environment's scaled observation into `out` (`len() × obs_len()`,
    /// row-major).
    pub fn observe(&mut self, out: &mut [f32]) {
        let len = self.obs_len();
        for (k, ep) in self.episodes.iter().enumerate() {
            let row = &mut out[k * len..(k + 1) * len];
            ep.observe_into(&mut self.raw);
            scale_obs(&self.raw, &mut row[..OBS_LEN]);
            self.memory.write_scaled(ep, &mut row[OBS_LEN..]);
        }
    }

    /// Steps every environment; finished episodes are replaced by fresh seeded ones.
    pub fn step(&mut self, actions: &[Action], out: &mut Vec<VecStep>) {
        assert_eq!(actions.len(), self.episodes.len());
        out.clear();
        for (k, &action) in actions.iter().enumerate() {
            let t = self.episodes[k].step(action);
            self.returns[k] += t.reward;
            let mut revisit = false;
            if self.track_revisits {
                let key = self.episodes[k].world.state_key();
                revisit = self.visited[k].contains(&key);
                if !revisit {
                    self.visited[k].push(key);
                }
            }
            let mut s = VecStep {
                reward: t.reward,
                terminated: t.terminated,
                truncated: t.truncated,
                revisit,
                finished: None,
            };
            if t.done() {
                let ep = &self.episodes[k];
                s.finished = Some((self.returns[k], ep.steps(), ep.is_success()));
                self.returns[k] = 0.0;
                self.episodes[k] = self.next_episode();
                if self.track_revisits {
                    self.visited[k] = vec![self.episodes[k].world.state_key()];
                }
            }
            out.push(s);
        }
    }
}

/// Prior sightings and prior views for a new episode whose observations carry `memory`
/// (`shares`: sightings, views); none without memory.
fn add_priors(rng: &mut ChaCha8Rng, memory: MemoryInputs, shares: (f64, f64), ep: &mut Episode) {
    if memory == MemoryInputs::None {
        return;
    }
    add_prior_sightings(rng, shares.0, ep);
    add_prior_views(rng, shares.1, ep);
}

/// With probability `share`, adds to `ep` the views from 1 to 4 poses on random empty cells.
fn add_prior_views(rng: &mut ChaCha8Rng, share: f64, ep: &mut Episode) {
    if share <= 0.0 || !rng.random_bool(share) {
        return;
    }
    let size = ep.world.size();
    let empty: Vec<(usize, usize)> = (1..size - 1)
        .flat_map(|y| (1..size - 1).map(move |x| (x, y)))
        .filter(|&(x, y)| ep.world.get(x, y) == Cell::Empty)
        .collect();
    if empty.is_empty() {
        return;
    }
    for _ in 0..rng.random_range(1..=4) {
        let pos = empty[rng.random_range(0..empty.len())];
        ep.add_prior_view(pos, rng.random_range(0..4));
    }
}

/// Marks each door of `ep` as seen before the start with probability `share`.
fn add_prior_sightings(rng: &mut ChaCha8Rng, share: f64, ep: &mut Episode) {
    if share <= 0.0 {
        return;
    }
    let doors: Vec<_> = ep.world.doors().collect();
    for (pos, color, state) in doors {
        if rng.random_bool(share) {
            ep.remember_door(color, pos, state == DoorState::Open);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::memory::MEMORY_LEN;
    use crate::env::{Cell, Color, DoorState};

    #[test]
    fn flags_steps_that_return_to_a_visited_state() {
        let mut envs = VecEnv::new(TaskSpec::open_one_door(Color::Red), 2, 7);
        envs.track_revisits();
        let mut out = Vec::new();
        let mut revisits = Vec::new();
        // Four left turns bring the agent back to where it started; the fifth turn is a
        // direction it already faced.
        for _ in 0..5 {
            envs.step(&[Action::Left, Action::Right], &mut out);
            assert!(out.iter().all(|s| s.finished.is_none()));
            revisits.push(out[0].revisit);
            assert_eq!(out[0].revisit, out[1].revisit);
        }
        assert_eq!(revisits, [false, false, false, true, true]);
        // Without tracking nothing is flagged.
        let mut plain = VecEnv::new(TaskSpec::open_one_door(Color::Red), 1, 7);
        for _ in 0..5 {
            plain.step(&[Action::Left], &mut out);
            assert!(!out[0].revisit);
        }
    }

    #[test]
    fn hidden_starts_put_the_target_out_of_view() {
        let spec = TaskSpec::open_one_door(Color::Red);
        let seen = |share: f64| {
            let mut envs = VecEnv::new(spec.clone(), 1, 11);
            envs.hidden_starts(share);
            (0..100)
                .filter(|_| envs.next_episode().sees_door(Color::Red))
                .count()
        };
        assert_eq!(seen(1.0), 0);
        let plain = seen(0.0);
        assert!(
            (20..80).contains(&plain),
            "{plain} of 100 start with the door in view"
        );
        let half = seen(0.5);
        assert!(half > 0 && half < plain, "{half} vs {plain}");
    }

    #[test]
    fn door_memory_rows_carry_prior_sightings() {
        let spec = TaskSpec::open_one_door(Color::Red);
        let known = |share: f64| {
            let mut envs = VecEnv::new(spec.clone(), 200, 12);
            envs.door_memory(share);
            assert_eq!(envs.obs_len(), OBS_LEN + MEMORY_LEN);
            let mut rows = vec![0f32; 200 * envs.obs_len()];
            envs.observe(&mut rows);
            let mut hidden_known = 0;
            for (ep, row) in envs.episodes().iter().zip(rows.chunks(envs.obs_len())) {
                let mut memory = [0f32; MEMORY_LEN];
                ep.door_memory_into(&mut memory);
                assert_eq!(&row[OBS_LEN..], &memory);
                let red_known = row[OBS_LEN + 4 * Color::Red.index()] == 1.0;
                assert_eq!(red_known, ep.door_memory().knows(Color::Red));
                if ep.sees_door(Color::Red) {
                    assert!(red_known, "a door in view is always known");
                }
                hidden_known += (red_known && !ep.sees_door(Color::Red)) as usize;
            }
            hidden_known
        };
        assert_eq!(
            known(0.0),
            0,
            "without prior sightings only seen doors are known"
        );
        let half = known(0.5);
        assert!(
            (20..110).contains(&half),
            "{half} of 200 know an unseen red door"
        );
        assert!(known(1.0) > half);
    }

    #[test]
    fn state_keys_tell_states_apart() {
        let ep = TaskSpec::open_one_door(Color::Red).generate(3);
        let mut world = ep.world.clone();
        let start = world.state_key();
        world.step(Action::Left);
        let turned = world.state_key();
        assert_ne!(start, turned);
        world.step(Action::Right);
        assert_eq!(world.state_key(), start);
        // A door changing state changes the key.
        let (pos, color, _) = world.doors().next().unwrap();
        let mut toggled = world.clone();
        toggled.set(
            pos.0,
            pos.1,
            Cell::Door {
                color,
                state: DoorState::Open,
            },
        );
        let mut closed = world.clone();
        closed.set(
            pos.0,
            pos.1,
            Cell::Door {
                color,
                state: DoorState::Closed,
            },
        );
        assert_ne!(toggled.state_key(), closed.state_key());
    }

    #[test]
    fn unseen_cell_rows_carry_prior_views() {
        use crate::env::memory::{UNSEEN_LEN, UNSEEN_SCALE};
        let spec = TaskSpec::open_one_door(Color::Blue);
        // Mean never-seen cells at the start, and whether every row matches its episode.
        let unseen = |share: f64| {
            let mut envs = VecEnv::new(spec.clone(), 200, 13);
            envs.memory_inputs(MemoryInputs::DoorsAndUnseen, 0.0, share);
            assert_eq!(envs.obs_len(), OBS_LEN + MEMORY_LEN + UNSEEN_LEN);
            let mut rows = vec![0f32; 200 * envs.obs_len()];
            envs.observe(&mut rows);
            let mut total = 0.0;
            for (ep, row) in envs.episodes().iter().zip(rows.chunks(envs.obs_len())) {
                let mut memory = vec![0f32; MEMORY_LEN + UNSEEN_LEN];
                MemoryInputs::DoorsAndUnseen.write_scaled(ep, &mut memory);
                assert_eq!(&row[OBS_LEN..], &memory[..]);
                total += row[OBS_LEN + MEMORY_LEN..].iter().sum::<f32>() * UNSEEN_SCALE;
            }
            total / 200.0
        };
        let (fresh, half, all) = (unseen(0.0), unseen(0.5), unseen(1.0));
        assert!(fresh > half && half > all, "{fresh} > {half} > {all}");
        assert!(all > 0.0 && fresh < 49.0, "{fresh}, {all}");
    }
}
