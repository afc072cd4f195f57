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

#[test]
fn observations_match_real_minigrid() {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/minigrid_golden.json"
    ))
    .expect("fixture present");
    let fixture: Fixture = serde_json::from_str(&text).expect("fixture parses");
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
