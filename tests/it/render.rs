//! `firl render`: pixels at known cells of the written PNGs, frame counts of the PNGs and of
//! the decoded GIF, and an episode of a fitted agent drawn through a real in-process server.

use super::cli::{LAYOUT, firl};
use super::service::{config, connect, paper_task_spec};
use firl::api::v1 as pb;
use firl::env::{Color, Episode, TaskSpec};
use image::{AnimationDecoder, RgbImage};
use std::path::Path;

fn png(dir: &Path, k: usize) -> RgbImage {
    image::open(dir.join(format!("frame-{k:04}.png")))
        .unwrap_or_else(|e| panic!("frame {k}: {e}"))
        .to_rgb8()
}

fn frame_files(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .unwrap()
        .filter(|e| {
            let name = e.as_ref().unwrap().file_name();
            let name = name.to_string_lossy();
            name.starts_with("frame-") && name.ends_with(".png")
        })
        .count()
}

fn gif_frames(dir: &Path) -> usize {
    let file = std::io::BufReader::new(std::fs::File::open(dir.join("episode.gif")).unwrap());
    let decoder = image::codecs::gif::GifDecoder::new(file).unwrap();
    decoder.into_frames().collect_frames().unwrap().len()
}

/// The pixel at fraction (fx, fy) of grid cell (x, y), `cell` pixels per cell.
fn at(img: &RgbImage, cell: u32, (x, y): (u32, u32), fx: f32, fy: f32) -> [u8; 3] {
    img.get_pixel(
        x * cell + (fx * cell as f32) as u32,
        y * cell + (fy * cell as f32) as u32,
    )
    .0
}

fn reddish(p: [u8; 3]) -> bool {
    p[0] >= 200 && p[1] <= 110 && p[2] <= 110
}

#[test]
fn frames_show_the_door_and_the_agent_where_the_layout_has_them() {
    let dir = tempfile::tempdir().unwrap();
    let layout = dir.path().join("layout.json");
    std::fs::write(&layout, LAYOUT).unwrap();
    let out = dir.path().join("frames");
    // The agent at (2, 3) faces east; the red door is at (4, 3): forward, open it, turn left.
    let stdout = firl(&[
        "render",
        "--layout",
        layout.to_str().unwrap(),
        "--actions",
        "forward,toggle,left",
        "--cell-size",
        "50",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout.starts_with("3 steps, return 1"), "{stdout}");
    assert_eq!(frame_files(&out), 4, "steps + 1 frames");
    assert_eq!(gif_frames(&out), 4, "the GIF holds the same frames");
    let cell = 50;
    let first = png(&out, 0);
    assert_eq!(first.width(), 9 * cell);
    assert!(first.height() > 9 * cell, "a caption band under the grid");
    // The closed red door: its outer frame red, its inside black (in view: lightened).
    assert!(reddish(at(&first, cell, (4, 3), 0.02, 0.5)));
    assert!(at(&first, cell, (4, 3), 0.3, 0.5)[0] < 100);
    // The blue door at (6, 6): its frame blue.
    let blue = at(&first, cell, (6, 6), 0.02, 0.5);
    assert!(
        blue[2] >= 200 && blue[0] <= 110 && blue[1] <= 110,
        "{blue:?}"
    );
    // The agent's triangle points east: red at the tip side, floor behind the base.
    assert!(reddish(at(&first, cell, (2, 3), 0.65, 0.5)));
    assert!(!reddish(at(&first, cell, (2, 3), 0.06, 0.5)));
    // After the toggle the door is open: a red strip at the tile's right, floor at its left.
    let opened = png(&out, 2);
    assert!(reddish(at(&opened, cell, (4, 3), 0.885, 0.5)));
    assert!(!reddish(at(&opened, cell, (4, 3), 0.3, 0.5)));
    // After turning left the agent at (3, 3) points north.
    let turned = png(&out, 3);
    assert!(reddish(at(&turned, cell, (3, 3), 0.5, 0.35)));
    assert!(!reddish(at(&turned, cell, (3, 3), 0.5, 0.94)));
    assert!(!reddish(at(&turned, cell, (3, 3), 0.8, 0.5)));

    // A second run into the same folder with fewer steps leaves no stale frames behind, and
    // the same seed draws the same bytes.
    firl(&[
        "render",
        "--instructor",
        "--seed",
        "4",
        "--out",
        out.to_str().unwrap(),
    ]);
    let again = dir.path().join("again");
    firl(&[
        "render",
        "--instructor",
        "--seed",
        "4",
        "--out",
        again.to_str().unwrap(),
    ]);
    let mut ep = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]).generate(4);
    let steps = firl::env::instructor::plan_within_limit(&ep).unwrap();
    for &a in &steps {
        ep.step(a);
    }
    assert!(ep.is_success());
    assert_eq!(frame_files(&out), steps.len() + 1);
    assert_eq!(gif_frames(&out), steps.len() + 1);
    assert_eq!(
        std::fs::read(out.join("episode.gif")).unwrap(),
        std::fs::read(again.join("episode.gif")).unwrap()
    );
}

#[test]
fn the_buttons_world_and_a_skill_episode_render() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("skill");
    // The embedded open-yellow skill on an OpenOneDoor(yellow) episode.
    let stdout = firl(&[
        "render",
        "--skill",
        "yellow",
        "--one-door",
        "yellow",
        "--seed",
        "7",
        "--out",
        out.to_str().unwrap(),
    ]);
    let steps: usize = stdout.split(' ').next().unwrap().parse().unwrap();
    assert_eq!(frame_files(&out), steps + 1, "{stdout}");
    assert_eq!(gif_frames(&out), steps + 1);

    let out = dir.path().join("buttons");
    let stdout = firl(&[
        "render",
        "--world",
        "buttons",
        "--seed",
        "3",
        "--cell-size",
        "16",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(stdout.starts_with("0 steps"), "{stdout}");
    let img = png(&out, 0);
    assert_eq!(img.width(), 16 * 9);
    // Each button's centre is drawn in its colour.
    let world = firl::robot::TaskSpec::press_buttons(vec![Color::Red, Color::Blue, Color::Yellow])
        .generate(3)
        .world;
    let scale = img.width() as f32 / 2.25;
    for b in &world.buttons {
        let p = img.get_pixel(
            ((b.pos[0] + 0.125) * scale) as u32,
            ((2.125 - b.pos[1]) * scale) as u32,
        );
        let want = firl::render::draw::palette(b.color);
        let close =
            p.0.iter()
                .zip(want)
                .all(|(&g, w)| (g as i32 - w as i32).abs() <= 80);
        assert!(close, "{} button at {:?}: {:?}", b.color, b.pos, p.0);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fitted_agent_is_drawn_through_a_real_server() {
    let dir = tempfile::tempdir().unwrap();
    let server = firl::server::start(&config(dir.path())).await.unwrap();
    let mut client = connect(server.addr).await;
    client
        .tasks
        .create_task(pb::CreateTaskRequest {
            spec: Some(paper_task_spec("doors3")),
        })
        .await
        .unwrap();
    let spec = TaskSpec::open_doors(vec![Color::Red, Color::Blue, Color::Yellow]);
    let demo = firl::demo::record_with_instructor(&spec, 1, 2_000_000_000)
        .demonstrations
        .remove(0);
    client.upload_demo("doors3", &demo, 8).await.unwrap();
    let job = client.fit("doors3").await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");

    // Through the library: every step names the pool skill the server chose.
    let seed = 3_000_000_000;
    let frames = firl::render::play::grid_agent(&mut client, "doors3", spec.generate(seed))
        .await
        .unwrap();
    let steps = frames.len() - 1;
    assert!(steps >= 1);
    for f in &frames[1..] {
        let who = &f.note.as_ref().unwrap().chooser;
        assert!(
            [
                "open-red v1",
                "open-blue v1",
                "open-yellow v1",
                "open-green v1",
                "open-purple v1",
                "open-grey v1"
            ]
            .contains(&who.as_str()),
            "{who}"
        );
    }
    // The same episode, replayed locally from the frames' actions, ends the same way.
    let mut ep: Episode = spec.generate(seed);
    for f in &frames[1..] {
        ep.step(f.note.as_ref().unwrap().action.parse().unwrap());
    }
    assert_eq!(
        ep.is_success(),
        frames.last().unwrap().outcome == Some(firl::render::play::Outcome::Success)
    );

    // Through the binary, as a person runs it: the same frame count in PNGs and the GIF.
    let out = dir.path().join("agent");
    let url = format!("http://{}", server.addr);
    let args = [
        "render".to_string(),
        "--server".into(),
        url,
        "--task".into(),
        "doors3".into(),
        "--order".into(),
        "red,blue,yellow".into(),
        "--seed".into(),
        seed.to_string(),
        "--out".into(),
        out.to_str().unwrap().into(),
    ];
    // Without --order it refuses (it used to play red,blue,yellow whatever the task was).
    let no_order: Vec<String> = args
        .iter()
        .filter(|a| !a.contains("red,") && *a != "--order")
        .cloned()
        .collect();
    let refused = tokio::task::spawn_blocking(move || {
        std::process::Command::new(env!("CARGO_BIN_EXE_firl"))
            .args(&no_order)
            .output()
            .unwrap()
    })
    .await
    .unwrap();
    assert_eq!(refused.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert!(
        stderr.contains("--task doors3: a server task does not record"),
        "{stderr}"
    );
    let stdout = tokio::task::spawn_blocking(move || {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        firl(&refs)
    })
    .await
    .unwrap();
    assert!(stdout.starts_with(&format!("{steps} steps")), "{stdout}");
    assert_eq!(frame_files(&out), steps + 1);
    assert_eq!(gif_frames(&out), steps + 1);
    server.stop().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_fitted_buttons_agent_is_drawn_through_a_real_server() {
    use super::buttons::{pool_dir, put, upload};
    let dir = tempfile::tempdir().unwrap();
    let mut cfg = config(dir.path());
    cfg.seed_builtin_skills = false;
    let server = firl::server::start(&cfg).await.unwrap();
    let mut client = connect(server.addr).await;
    let mut pool = Vec::new();
    for skill in &firl::learn::buttons::firl::load_pool(&pool_dir()).unwrap() {
        let v = put(&mut client, skill).await;
        pool.push(pb::SkillRef {
            name: v.name,
            version: v.version,
        });
    }
    let task = pb::TaskSpec {
        name: "rgb".into(),
        description: String::new(),
        pool,
        observation: Some(pb::ObservationSelection {
            kind: Some(pb::observation_selection::Kind::Minimal(true)),
        }),
        fit: Some(pb::FitConfig {
            loss: pb::Loss::ReturnToGo as i32,
            ..Default::default()
        }),
        auto_refit: false,
        rollout: None,
        learn_from_corrections: false,
    };
    client
        .tasks
        .create_task(pb::CreateTaskRequest { spec: Some(task) })
        .await
        .unwrap();
    let spec = firl::robot::TaskSpec::press_buttons(vec![Color::Red, Color::Green, Color::Blue]);
    let demo = firl::demo::record::<firl::world::Buttons>(&spec, 1, 1_000)
        .unwrap()
        .demonstrations
        .remove(0);
    let steps = demo
        .steps
        .iter()
        .map(firl::server::convert::pb_demo_step)
        .collect();
    upload(&mut client, "rgb", steps).await.unwrap();
    let job = client.fit("rgb").await.unwrap();
    assert_eq!(job.state, pb::JobState::Succeeded as i32, "{job:?}");

    let out = dir.path().join("buttons-agent");
    let url = format!("http://{}", server.addr);
    let args: Vec<String> = [
        "render",
        "--world",
        "buttons",
        "--order",
        "red,green,blue",
        "--server",
        &url,
        "--task",
        "rgb",
        "--seed",
        "5",
        "--cell-size",
        "12",
        "--out",
        out.to_str().unwrap(),
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let stdout = tokio::task::spawn_blocking(move || {
        let refs: Vec<&str> = args.iter().map(String::as_str).collect();
        firl(&refs)
    })
    .await
    .unwrap();
    let steps: usize = stdout.split(' ').next().unwrap().parse().unwrap();
    assert!(steps >= 1, "{stdout}");
    assert_eq!(frame_files(&out), steps + 1);
    assert_eq!(gif_frames(&out), steps + 1);
    server.stop().await.unwrap();
}

/// A built-in press skill plays by colour from any directory (the buttons world had no
/// embedded skills: only a package folder worked, so only inside the repository).
#[test]
fn a_built_in_press_skill_plays_by_colour_outside_the_repository() {
    let dir = tempfile::tempdir().unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_firl"))
        .current_dir(dir.path())
        .args([
            "render",
            "--world",
            "buttons",
            "--skill",
            "red",
            "--one-door",
            "red",
        ])
        .args(["--seed", "1", "--cell-size", "8", "--out", "r"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let steps: usize = stdout.split(' ').next().unwrap().parse().unwrap();
    assert!(steps >= 1, "{stdout}");
    assert_eq!(frame_files(&dir.path().join("r")), steps + 1);
}
