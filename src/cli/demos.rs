//! `firl demo record`: demonstrations by a world's instructor; `firl demo upload|list|delete`:
//! a task's demonstrations over gRPC. Uploads read a
//! `firl-demos` file (`firl demo record`) or a JSON steps file of wire steps.

use super::output::{call, or_dash, progress_bar, rows_table, time};
use super::remote::{RemoteArgs, block_on, read_input, usage};
use super::{TaskArgs, World as WorldName};
use crate::api::v1 as pb;
use crate::demo::{self, DemoFile};
use crate::world::{Buttons, Grid, Valves, World};
use anyhow::Result;
use clap::Subcommand;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Subcommand, Debug)]
pub enum DemoServerCommand {
    /// Upload demonstrations of a task: every demonstration of a firl-demos file (or one,
    /// --index), or the steps of a JSON steps file (docs/operator-cli.md; `-` reads stdin).
    Upload {
        task: String,
        file: PathBuf,
        /// Of a firl-demos file: only this demonstration (0-based).
        #[arg(long)]
        index: Option<usize>,
        /// The stored description [default: the file's recorder and episode seed, or the steps
        /// file's own].
        #[arg(long)]
        description: Option<String>,
        /// The MiniGrid grid side, walls included, for steps that send only the 147 image
        /// values (the server reckons their memory) [default: a firl-demos file's task size, a
        /// steps file's "grid_size", else 9].
        #[arg(long)]
        grid_size: Option<u32>,
        /// Steps per message after the header.
        #[arg(long, default_value_t = 64, value_parser = clap::value_parser!(u32).range(1..))]
        chunk_steps: u32,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// A task's stored demonstrations.
    List {
        task: String,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Delete one stored demonstration (the next fit no longer uses it).
    Delete {
        task: String,
        id: u64,
        #[command(flatten)]
        remote: RemoteArgs,
    },
}

/// A JSON steps file: `{"feature_names": [...], "description": "...", "grid_size": N,
/// "steps": [...]}`, or just the array of steps.
#[derive(Deserialize)]
#[serde(untagged)]
enum StepsFile {
    Steps(Vec<StepJson>),
    Object {
        #[serde(default)]
        feature_names: Vec<String>,
        #[serde(default)]
        description: String,
        #[serde(default)]
        grid_size: u32,
        steps: Vec<StepJson>,
    },
}

/// One step as the wire's `DemoStep`: raw observation values, the minimal observation, the
/// named features, a discrete `action` or a `continuous_action`, the reward.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct StepJson {
    observation: Vec<f32>,
    #[serde(default)]
    minimal: Vec<f32>,
    #[serde(default)]
    features: Vec<f32>,
    action: Option<u32>,
    #[serde(default)]
    continuous_action: Vec<f32>,
    #[serde(default)]
    reward: f32,
}

/// `--json` form of a stored demonstration.
#[derive(Serialize, Debug)]
pub struct DemoView {
    pub task: String,
    pub id: u64,
    pub steps: u32,
    pub total_reward: f32,
    pub description: String,
    pub created: Option<String>,
    /// Kept by a session after a takeover (docs/service.md "Corrections").
    pub correction: bool,
}

impl From<pb::Demonstration> for DemoView {
    fn from(d: pb::Demonstration) -> DemoView {
        DemoView {
            task: d.task,
            id: d.id,
            steps: d.steps,
            total_reward: d.total_reward,
            description: d.description,
            created: time(d.created.as_ref()),
            correction: d.correction,
        }
    }
}

fn demos_table(demos: &[DemoView]) -> comfy_table::Table {
    let rows = demos
        .iter()
        .map(|d| {
            vec![
                d.id.to_string(),
                d.task.clone(),
                d.steps.to_string(),
                d.total_reward.to_string(),
                // A correction's description says so ("correction: episode …").
                or_dash(Some(d.description.clone())),
                or_dash(d.created.clone()),
            ]
        })
        .collect();
    let headers = ["id", "task", "steps", "return", "description", "created"];
    rows_table(&headers, &["id", "steps", "return"], rows)
}

/// One upload: its description, feature names, grid side (0: the server's default) and wire
/// steps.
struct Upload {
    description: String,
    feature_names: Vec<String>,
    grid_size: u32,
    steps: Vec<pb::DemoStep>,
}

/// The uploads of one world's demonstrations file (all, or the one at `index`).
fn world_uploads<W: World>(
    bytes: &[u8],
    origin: &str,
    index: Option<usize>,
) -> Result<Vec<Upload>> {
    let file = DemoFile::<W>::parse(bytes, origin).map_err(|e| usage(format!("{e:#}")))?;
    let count = file.demonstrations.len();
    let chosen: Vec<_> = match index {
        Some(i) if i >= count => {
            return Err(usage(format!(
                "--index {i}: {origin} holds {count} demonstrations"
            )));
        }
        Some(i) => vec![&file.demonstrations[i]],
        None => file.demonstrations.iter().collect(),
    };
    Ok(chosen
        .into_iter()
        .map(|d| Upload {
            description: format!("{} demonstration, episode seed {}", file.recorder, d.seed),
            feature_names: file.feature_names.clone(),
            grid_size: W::grid_size(&file.task) as u32,
            steps: d.steps.iter().map(crate::api::wire::demo_step).collect(),
        })
        .collect())
}

/// The uploads a file holds, checked before anything is sent.
fn read_uploads(path: &Path, index: Option<usize>) -> Result<Vec<Upload>> {
    let bytes = read_input(path, "demonstrations")?;
    let origin = path.display().to_string();
    let value: serde_json::Value = serde_json::from_slice(&bytes)
        .map_err(|e| usage(format!("demonstrations {origin}: not JSON: {e}")))?;
    match value.get("format").and_then(|f| f.as_str()) {
        Some(Grid::DEMO_FORMAT) => return world_uploads::<Grid>(&bytes, &origin, index),
        Some(Buttons::DEMO_FORMAT) => return world_uploads::<Buttons>(&bytes, &origin, index),
        Some(Valves::DEMO_FORMAT) => return world_uploads::<Valves>(&bytes, &origin, index),
        Some(other) => {
            return Err(usage(format!(
                "demonstrations {origin}: format {other:?} is none of {:?}, {:?}, {:?}",
                Grid::DEMO_FORMAT,
                Buttons::DEMO_FORMAT,
                Valves::DEMO_FORMAT
            )));
        }
        None => {}
    }
    if index.is_some() {
        return Err(usage("--index: only for demonstrations files"));
    }
    let file: StepsFile = serde_json::from_value(value).map_err(|e| {
        usage(format!(
            "demonstrations {origin}: neither a firl-demos file nor a JSON steps file \
             (an array of steps, or an object with \"steps\"): {e}"
        ))
    })?;
    let (feature_names, description, grid_size, steps) = match file {
        StepsFile::Steps(steps) => (Vec::new(), String::new(), 0, steps),
        StepsFile::Object {
            feature_names,
            description,
            grid_size,
            steps,
        } => (feature_names, description, grid_size, steps),
    };
    let steps = steps
        .into_iter()
        .enumerate()
        .map(|(i, s)| {
            let action = match (s.action, s.continuous_action.is_empty()) {
                (Some(a), true) => a,
                (None, false) => 0,
                (Some(_), false) => {
                    return Err(usage(format!(
                        "{origin}: steps[{i}]: action and continuous_action both set; a step has one"
                    )));
                }
                (None, true) => {
                    return Err(usage(format!(
                        "{origin}: steps[{i}]: no action (set action, or continuous_action)"
                    )));
                }
            };
            Ok(pb::DemoStep {
                observation: s.observation,
                minimal: s.minimal,
                features: s.features,
                action,
                continuous_action: s.continuous_action,
                reward: s.reward,
            })
        })
        .collect::<Result<Vec<_>>>()?;
    if steps.is_empty() {
        return Err(usage(format!("{origin}: no steps")));
    }
    Ok(vec![Upload {
        description,
        feature_names,
        grid_size,
        steps,
    }])
}

// Long (~100 lines): one arm per `firl demo` server subcommand, each a call and its
// printing; kept as one table of the subcommands.
pub fn run(cmd: DemoServerCommand) -> Result<()> {
    block_on(async move {
        match cmd {
            DemoServerCommand::Upload {
                task,
                file,
                index,
                description,
                grid_size,
                chunk_steps,
                remote,
            } => {
                let uploads = read_uploads(&file, index)?;
                let printer = remote.printer();
                let mut client = remote.client().await?;
                let total: usize = uploads.iter().map(|u| u.steps.len()).sum();
                let bar = progress_bar(
                    printer,
                    total as u64,
                    "uploading {bar:40} {pos}/{len} steps",
                );
                let mut stored = Vec::new();
                for (k, u) in uploads.into_iter().enumerate() {
                    let header = pb::DemoHeader {
                        task: task.clone(),
                        feature_names: u.feature_names,
                        description: description.clone().unwrap_or(u.description),
                        grid_size: grid_size.unwrap_or(u.grid_size),
                    };
                    let tick = bar.clone();
                    let reply = call(
                        format!(
                            "uploading demonstration {k} of {} to task {task:?}",
                            file.display()
                        ),
                        async {
                            client
                                .upload_steps_with_progress(
                                    header,
                                    u.steps,
                                    chunk_steps as usize,
                                    Box::new(move |n| tick.inc(n)),
                                )
                                .await
                                .map(tonic::Response::new)
                        },
                    )
                    .await;
                    match reply {
                        Ok(d) => stored.push(DemoView::from(d)),
                        Err(e) => {
                            bar.finish_and_clear();
                            if !stored.is_empty() {
                                eprintln!(
                                    "uploaded before the failure:\n{}",
                                    demos_table(&stored).trim_fmt()
                                );
                            }
                            return Err(e);
                        }
                    }
                }
                bar.finish_and_clear();
                printer.show(stored.as_slice(), demos_table)
            }
            DemoServerCommand::List { task, remote } => {
                let mut client = remote.client().await?;
                let reply = call(
                    format!("listing the demonstrations of task {task:?}"),
                    client
                        .demos
                        .list_demonstrations(pb::ListDemonstrationsRequest { task }),
                )
                .await?;
                let demos: Vec<DemoView> = reply
                    .demonstrations
                    .into_iter()
                    .map(DemoView::from)
                    .collect();
                remote.printer().show(demos.as_slice(), demos_table)
            }
            DemoServerCommand::Delete { task, id, remote } => {
                let mut client = remote.client().await?;
                call(
                    format!("deleting demonstration {id} of task {task:?}"),
                    client
                        .demos
                        .delete_demonstration(pb::DeleteDemonstrationRequest {
                            task: task.clone(),
                            id,
                        }),
                )
                .await?;
                let deleted = serde_json::json!({"task": task, "id": id, "deleted": true});
                remote.printer().line(&deleted, || {
                    format!("deleted demonstration {id} of task {task:?}")
                })
            }
        }
    })
}

#[derive(Subcommand, Debug)]
pub enum DemoCommand {
    /// Record demonstrations with a world's instructor (the grid world's optimal planner, the
    /// buttons world's A* pursuit); episodes it does not solve are skipped and counted.
    Record {
        /// Which world.
        #[arg(long, value_enum, default_value = "opendoors")]
        world: WorldName,
        #[command(flatten)]
        task: TaskArgs,
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 1)]
        episodes: usize,
        /// Base seed; episode i uses seed + i.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    #[command(flatten)]
    Server(DemoServerCommand),
}

pub fn run_command(cmd: DemoCommand) -> Result<()> {
    match cmd {
        DemoCommand::Server(cmd) => run(cmd),
        DemoCommand::Record {
            world,
            task,
            episodes,
            seed,
            out,
        } => match world {
            WorldName::Opendoors => {
                record_demos::<crate::world::Grid>(task.grid()?, episodes, seed, &out)
            }
            WorldName::Buttons => {
                record_demos::<crate::world::Buttons>(task.buttons()?, episodes, seed, &out)
            }
        },
    }
}

/// `firl demo record`: `episodes` instructor demonstrations of `task` in world `W`.
fn record_demos<W: crate::world::World>(
    task: W::Task,
    episodes: usize,
    seed: u64,
    out: &std::path::Path,
) -> Result<()> {
    let file = demo::record::<W>(&task, episodes, seed)?;
    file.save(out)?;
    let lengths: Vec<usize> = file.demonstrations.iter().map(|d| d.steps.len()).collect();
    println!(
        "{task}: recorded {} demonstrations to {} (attempted {}, skipped {} the instructor did not solve); lengths {:?}",
        file.demonstrations.len(),
        out.display(),
        file.attempted,
        file.skipped,
        lengths
    );
    Ok(())
}
