//! Replays observations recorded from the real Farama Minigrid (`scripts/minigrid_golden.py`)
//! and requires every one to be identical.

use firl::env::{Action, Cell, Color, Episode, Layout};
use serde::Deserialize;

#[derive(Deserialize)]
struct Fixture {
    format: String,
    minigrid_version: String,
    cases: Vec<Case>,
}

#[derive(Deserialize)]
struct Case {
    id: usize,
    name: String,
    layout: Layout,
    actions: Vec<usize>,
    steps: Vec<Step>,
}

#[derive(Deserialize)]
struct Step {
    obs: Vec<u8>,
    agent: [usize; 3],
    carrying: Option<Carried>,
}

#[derive(Deserialize, PartialEq, Debug)]
struct Carried {
    #[serde(rename = "type")]
    kind: String,
    color: Color,
}

fn carried(cell: Option<Cell>) -> Option<Carried> {
    cell.map(|c| match c {
        Cell::Key(color) => Carried {
            kind: "key".into(),
            color,
        },
        Cell::Ball(color) => Carried {
            kind: "ball".into(),
            color,
        },
        other => panic!("carrying a non-pickable {other:?}"),
    })
}

fn load_fixture() -> Fixture {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/minigrid_golden.json"
    ))
    .expect("fixture present");
    serde_json::from_str(&text).expect("fixture parses")
}

#[test]
fn observations_match_real_minigrid() {
    let fixture = load_fixture();
    assert_eq!(fixture.format, "firl-minigrid-golden/1");
    assert!(
        fixture.minigrid_version.starts_with('3'),
        "recorded with Minigrid 3.x"
    );
    assert!(
        fixture.cases.len() >= 300,
        "only {} cases",
        fixture.cases.len()
    );
    let mut compared = 0;
    for case in &fixture.cases {
        let mut episode =
            Episode::from_layout(&case.layout).unwrap_or_else(|e| panic!("case {}: {e}", case.id));
        assert_eq!(case.steps.len(), case.actions.len() + 1);
        for (t, expected) in case.steps.iter().enumerate() {
            if t > 0 {
                episode.step(Action::from_index(case.actions[t - 1]).expect("valid action"));
            }
            let w = &episode.world;
            let ctx = || {
                format!(
                    "case {} ({}), step {t}, actions {:?}",
                    case.id,
                    case.name,
                    &case.actions[..t]
                )
            };
            assert_eq!(
                episode.observe().to_vec(),
                expected.obs,
                "observation differs: {}",
                ctx()
            );
            assert_eq!(
                [w.agent_pos.0, w.agent_pos.1, w.agent_dir as usize],
                expected.agent,
                "agent differs: {}",
                ctx()
            );
            assert_eq!(
                carried(w.carrying),
                expected.carrying,
                "carrying differs: {}",
                ctx()
            );
            compared += 1;
        }
    }
    assert!(compared > 10_000, "compared only {compared} observations");
}

/// The door memory as any MiniGrid client computes it from what Minigrid returns (the image
/// and the agent's pose), following docs/worlds.md's recipe: every door cell the image shows,
/// except the agent's own cell, is recorded at `agent + ahead·f + right·r`, later cells in
/// image order overwriting earlier ones of the same colour.
fn client_side_memory(memory: &mut [Option<((i32, i32), bool)>; 6], obs: &[u8], agent: [usize; 3]) {
    const DIR: [(i32, i32); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];
    let (f, r) = (DIR[agent[2]], DIR[(agent[2] + 1) % 4]);
    for i in 0..7 {
        for j in 0..7 {
            let cell = &obs[(i * 7 + j) * 3..(i * 7 + j) * 3 + 3];
            if cell[0] != 4 || (i, j) == (3, 6) {
                continue;
            }
            let (ahead, right) = (6 - j as i32, i as i32 - 3);
            let pos = (
                agent[0] as i32 + ahead * f.0 + right * r.0,
                agent[1] as i32 + ahead * f.1 + right * r.1,
            );
            memory[usize::from(cell[1])] = Some((pos, cell[2] == 0));
        }
    }
}

fn client_side_values(memory: &[Option<((i32, i32), bool)>; 6], agent: [usize; 3]) -> Vec<i32> {
    const DIR: [(i32, i32); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];
    let (f, r) = (DIR[agent[2]], DIR[(agent[2] + 1) % 4]);
    memory
        .iter()
        .flat_map(|seen| match *seen {
            None => [0, 0, 0, 0],
            Some(((x, y), open)) => {
                let (dx, dy) = (x - agent[0] as i32, y - agent[1] as i32);
                [1, open as i32, dx * f.0 + dy * f.1, dx * r.0 + dy * r.1]
            }
        })
        .collect()
}

#[test]
fn door_memory_matches_the_recipe_applied_to_real_minigrid_output() {
    let fixture = load_fixture();
    let (mut compared, mut remembered) = (0, 0);
    for case in &fixture.cases {
        let mut episode = Episode::from_layout(&case.layout).unwrap();
        let mut memory = [None; 6];
        for (t, expected) in case.steps.iter().enumerate() {
            if t > 0 {
                episode.step(Action::from_index(case.actions[t - 1]).unwrap());
            }
            client_side_memory(&mut memory, &expected.obs, expected.agent);
            let want = client_side_values(&memory, expected.agent);
            let got = episode.door_memory().raw(&episode.world).to_vec();
            assert_eq!(got, want, "case {} ({}), step {t}", case.id, case.name);
            compared += 1;
            remembered += want.chunks(4).filter(|v| v[0] == 1).count();
        }
    }
    assert!(
        compared > 10_000 && remembered > 1_000,
        "{compared} steps, {remembered} doors remembered"
    );
}

/// The unseen-cell counts as any MiniGrid client computes them, following docs/worlds.md's
/// recipe: every image cell whose type is not `unseen` (0) marks its world cell
/// `agent + ahead·f + right·r` (inside the grid) as seen; the counts are the never-seen
/// interior cells by sector of their offset from the agent: `|right| <= |ahead|` ahead or
/// behind by the sign of `ahead`, the others right or left by the sign of `right`.
fn client_side_unseen(seen: &mut [bool], size: usize, obs: &[u8], agent: [usize; 3]) -> Vec<i32> {
    const DIR: [(i32, i32); 4] = [(1, 0), (0, 1), (-1, 0), (0, -1)];
    let (f, r) = (DIR[agent[2]], DIR[(agent[2] + 1) % 4]);
    let n = size as i32;
    for i in 0..7 {
        for j in 0..7 {
            if obs[(i * 7 + j) * 3] == 0 {
                continue;
            }
            let (ahead, right) = (6 - j as i32, i as i32 - 3);
            let x = agent[0] as i32 + ahead * f.0 + right * r.0;
            let y = agent[1] as i32 + ahead * f.1 + right * r.1;
            if (0..n).contains(&x) && (0..n).contains(&y) {
                seen[(y * n + x) as usize] = true;
            }
        }
    }
    let mut counts = vec![0; 4];
    for y in 1..n - 1 {
        for x in 1..n - 1 {
            if seen[(y * n + x) as usize] {
                continue;
            }
            let (dx, dy) = (x - agent[0] as i32, y - agent[1] as i32);
            let (ahead, right) = (dx * f.0 + dy * f.1, dx * r.0 + dy * r.1);
            let sector = if right.abs() <= ahead.abs() {
                if ahead > 0 { 0 } else { 2 }
            } else if right > 0 {
                1
            } else {
                3
            };
            counts[sector] += 1;
        }
    }
    counts
}

#[test]
fn unseen_cell_counts_match_the_recipe_applied_to_real_minigrid_output() {
    let fixture = load_fixture();
    let (mut compared, mut unexplored) = (0, 0);
    for case in &fixture.cases {
        let mut episode = Episode::from_layout(&case.layout).unwrap();
        let size = case.layout.size;
        let mut seen = vec![false; size * size];
        for (t, expected) in case.steps.iter().enumerate() {
            if t > 0 {
                episode.step(Action::from_index(case.actions[t - 1]).unwrap());
            }
            let want = client_side_unseen(&mut seen, size, &expected.obs, expected.agent);
            let got = episode.explored().unseen_sectors(&episode.world).to_vec();
            assert_eq!(got, want, "case {} ({}), step {t}", case.id, case.name);
            compared += 1;
            unexplored += want.iter().filter(|&&c| c > 0).count();
        }
    }
    assert!(
        compared > 10_000 && unexplored > 10_000,
        "{compared} steps, {unexplored} sectors with unseen cells"
    );
}
