//! `firl task create|show|list|pool|set-fit`: tasks over gRPC (outcomes and rollout commands in
//! [`super::rollout`]).

use super::output::{Printer, call, rows_table};
use super::remote::{RemoteArgs, block_on, read_input, usage};
use super::rollout::{RolloutCommand, RolloutFlags};
pub use super::task_spec::{
    FitJson, GateJson, InputJson, LossJson, MatchJson, SkillRefView, TaskSpecView, parse_skill_ref,
    skill_ref_view,
};
pub use super::task_view::{TaskView, show_task};
use super::task_view::{joined, task_table, tasks_table};
use crate::api::v1 as pb;
use anyhow::Result;
use clap::{Args, Subcommand, ValueEnum};
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum TaskCommand {
    /// Create a task: its pool of skills, what the controller reads, fit options, auto_refit
    /// (flags, or a JSON task spec file).
    Create(Box<CreateArgs>),
    /// One task, with its current controller.
    Show {
        name: String,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Every task (all pages).
    List {
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Print a task's pool, or change it (one atomic UpdatePool; a task with auto_refit is
    /// refitted by the server).
    Pool {
        task: String,
        /// Replace the pool with these skills (NAME follows the latest version, NAME@N pins N).
        #[arg(long, value_delimiter = ',', value_parser = parse_skill_ref, conflicts_with_all = ["add", "remove"])]
        set: Vec<SkillRefView>,
        /// Add (or repin) these skills.
        #[arg(long, value_delimiter = ',', value_parser = parse_skill_ref)]
        add: Vec<SkillRefView>,
        /// Remove the skills of these names.
        #[arg(long, value_delimiter = ',')]
        remove: Vec<String>,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Replace a task's fit settings (one SetFit; the live controller stays, the next fit
    /// uses them; a task with auto_refit is refitted by the server).
    SetFit {
        task: String,
        #[command(flatten)]
        fit: FitFlags,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    #[command(flatten)]
    Rollout(RolloutCommand),
}

#[derive(Args, Debug)]
pub struct CreateArgs {
    /// The task's name (required without --spec; with it, replaces the file's).
    #[arg(required_unless_present = "spec")]
    pub name: Option<String>,
    /// A JSON task spec file (the `spec` of `firl task show --json`; `-` reads stdin).
    #[arg(long, conflicts_with_all = ["pool", "description", "input", "features", "max_features", "loss", "hidden", "learning_rate", "max_epochs", "fit_seed", "action_epsilon", "action_match", "min_stage_evidence", "min_coverage", "min_decisive_agreement", "min_agreement", "auto_refit", "mode", "canary_share", "min_episodes", "max_episodes", "margin", "learn_from_corrections"])]
    pub spec: Option<PathBuf>,
    /// The pool: skills NAME (following the latest version) or NAME@N (pinned to version N)
    /// [default: the six built-in skills open-red … open-grey, following the latest].
    #[arg(long, value_delimiter = ',', value_parser = parse_skill_ref)]
    pub pool: Vec<SkillRefView>,
    #[arg(long)]
    pub description: Option<String>,
    /// What the controller reads.
    #[arg(long, value_enum, default_value = "minimal")]
    pub input: InputFlag,
    /// With --input features: the feature names (docs/worlds.md "Tasks").
    #[arg(long, value_delimiter = ',')]
    pub features: Vec<String>,
    /// With --input auto: the most features to select.
    #[arg(long, default_value_t = 4)]
    pub max_features: u32,
    #[command(flatten)]
    pub fit: FitFlags,
    /// Refit from the stored demonstrations when the pool changes or a followed skill gets a
    /// new version.
    #[arg(long)]
    pub auto_refit: bool,
    #[command(flatten)]
    pub rollout: RolloutFlags,
    /// Fits also use the correction demonstrations ActStream sessions keep after a person
    /// takes over and the episode then succeeds (docs/service.md "Corrections").
    #[arg(long)]
    pub learn_from_corrections: bool,
    #[command(flatten)]
    pub remote: RemoteArgs,
}

/// A task's fit settings (`task create`, `task set-fit`); unset flags take the server's
/// defaults.
#[derive(Args, Debug)]
pub struct FitFlags {
    /// The fit's loss [server default: reward].
    #[arg(long, value_enum)]
    pub loss: Option<LossJson>,
    /// The controller's hidden widths [server default: 32].
    #[arg(long, value_delimiter = ',')]
    pub hidden: Vec<u32>,
    /// [server default: 0.02]
    #[arg(long)]
    pub learning_rate: Option<f64>,
    /// [server default: 2000]
    #[arg(long)]
    pub max_epochs: Option<u32>,
    /// Seed of the fit [default: 0].
    #[arg(long)]
    pub fit_seed: Option<u64>,
    /// Continuous skills: the match distance ε in units of each action range [server
    /// default: chosen at each fit from the demonstrations and the pool; docs/firl.md "Quality gate"].
    #[arg(long)]
    pub action_epsilon: Option<f32>,
    /// Continuous skills: threshold (the paper's) or graded indicator [server default: graded
    /// with the automatic ε, threshold with --action-epsilon].
    #[arg(long, value_enum)]
    pub action_match: Option<MatchJson>,
    /// Quality gate: every stage needs a skill explaining its actions by at least this many
    /// nats per step over a random policy (discrete skills) or the pool's average skill
    /// (continuous ones) [server default: -1].
    #[arg(long)]
    pub min_stage_evidence: Option<f64>,
    /// Quality gate: fraction of demonstration steps some skill must match [server default: 0.5].
    #[arg(long)]
    pub min_coverage: Option<f64>,
    /// Quality gate: fraction of decisive steps (reward above the demonstration's median) the
    /// fitted controller must match [server default: 1].
    #[arg(long)]
    pub min_decisive_agreement: Option<f64>,
    /// Quality gate: fraction of all steps the fitted controller must match [server default:
    /// 0.5].
    #[arg(long)]
    pub min_agreement: Option<f64>,
}

impl FitFlags {
    pub fn fit_json(&self) -> FitJson {
        FitJson {
            loss: self.loss.unwrap_or_default(),
            hidden: self.hidden.clone(),
            learning_rate: self.learning_rate.unwrap_or(0.0),
            max_epochs: self.max_epochs.unwrap_or(0),
            seed: self.fit_seed.unwrap_or(0),
            action_epsilon: self.action_epsilon.unwrap_or(0.0),
            action_match: self.action_match.unwrap_or_default(),
            gate: GateJson {
                min_stage_evidence: self.min_stage_evidence,
                min_coverage: self.min_coverage,
                min_decisive_agreement: self.min_decisive_agreement,
                min_agreement: self.min_agreement,
            },
        }
    }
}

#[derive(ValueEnum, Clone, Copy, Debug)]
pub enum InputFlag {
    /// The minimal observation s^m sent with each step.
    Minimal,
    /// The full observation.
    Full,
    /// The features named by --features.
    Features,
    /// At most --max-features features chosen automatically.
    Auto,
}

fn create_spec(args: &CreateArgs) -> Result<TaskSpecView> {
    if let Some(path) = &args.spec {
        let mut spec: TaskSpecView = serde_json::from_slice(&read_input(path, "--spec")?)
            .map_err(|e| usage(format!("--spec {}: {e}", path.display())))?;
        if let Some(name) = &args.name {
            spec.name = name.clone();
        }
        return Ok(spec);
    }
    let input = match args.input {
        InputFlag::Minimal => InputJson::Minimal,
        InputFlag::Full => InputJson::Full,
        InputFlag::Features if args.features.is_empty() => {
            return Err(usage("--input features needs --features NAME,…"));
        }
        InputFlag::Features => InputJson::Features(args.features.clone()),
        InputFlag::Auto => InputJson::Automatic(args.max_features),
    };
    let pool = if args.pool.is_empty() {
        crate::client::builtin_pool()
            .into_iter()
            .map(skill_ref_view)
            .collect()
    } else {
        args.pool.clone()
    };
    Ok(TaskSpecView {
        name: args
            .name
            .clone()
            .expect("clap requires a name without --spec"),
        description: args.description.clone().unwrap_or_default(),
        pool,
        input,
        fit: args.fit.fit_json(),
        auto_refit: args.auto_refit,
        rollout: args.rollout.policy(),
        learn_from_corrections: args.learn_from_corrections,
    })
}

pub fn run(cmd: TaskCommand) -> Result<()> {
    block_on(async move {
        match cmd {
            TaskCommand::Create(args) => {
                let spec = create_spec(&args)?;
                let mut client = args.remote.client().await?;
                let task = call(
                    format!("creating task {:?}", spec.name),
                    client.tasks.create_task(pb::CreateTaskRequest {
                        spec: Some((&spec).into()),
                    }),
                )
                .await?;
                show_task(&args.remote, task)
            }
            TaskCommand::Rollout(cmd) => super::rollout::run(cmd).await,
            TaskCommand::SetFit { task, fit, remote } => {
                let mut client = remote.client().await?;
                let updated = call(
                    format!("setting the fit of task {task:?}"),
                    client.tasks.set_fit(pb::SetFitRequest {
                        task: task.clone(),
                        fit: Some(pb::FitConfig::from(&fit.fit_json())),
                    }),
                )
                .await?;
                show_task(&remote, updated)
            }
            TaskCommand::Show { name, remote } => {
                let mut client = remote.client().await?;
                let view = task_with_controller(&mut client, &name).await?;
                remote.printer().show(&view, task_table)
            }
            TaskCommand::List { remote } => {
                let mut client = remote.client().await?;
                let mut tasks = Vec::new();
                let mut page_token = String::new();
                loop {
                    let page = call(
                        "listing tasks",
                        client.tasks.list_tasks(pb::ListTasksRequest {
                            page_size: 100,
                            page_token,
                        }),
                    )
                    .await?;
                    tasks.extend(page.tasks.into_iter().map(TaskView::from));
                    if page.next_page_token.is_empty() {
                        break;
                    }
                    page_token = page.next_page_token;
                }
                remote.printer().show(tasks.as_slice(), tasks_table)
            }
            TaskCommand::Pool {
                task,
                set,
                add,
                remove,
                remote,
            } => {
                let printer = remote.printer();
                let mut client = remote.client().await?;
                let current = task_with_controller(&mut client, &task).await?;
                if set.is_empty() && add.is_empty() && remove.is_empty() {
                    return show_pool(printer, &current);
                }
                let pool = edited_pool(&current.spec.pool, set, add, &remove)?;
                let updated = call(
                    format!("updating the pool of task {task:?}"),
                    client.tasks.update_pool(pb::UpdatePoolRequest {
                        task: task.clone(),
                        pool: pool
                            .iter()
                            .map(|r| pb::SkillRef {
                                name: r.name.clone(),
                                version: r.version,
                            })
                            .collect(),
                    }),
                )
                .await?;
                show_pool(printer, &TaskView::from(updated))
            }
        }
    })
}

/// The pool after `--set`, or after `--remove` then `--add` (an added name already in the
/// pool is repinned in place).
fn edited_pool(
    current: &[SkillRefView],
    set: Vec<SkillRefView>,
    add: Vec<SkillRefView>,
    remove: &[String],
) -> Result<Vec<SkillRefView>> {
    if !set.is_empty() {
        return Ok(set);
    }
    for name in remove {
        if !current.iter().any(|r| &r.name == name) {
            return Err(usage(format!(
                "--remove {name}: not in the pool ({})",
                joined(current)
            )));
        }
    }
    let mut pool: Vec<SkillRefView> = current
        .iter()
        .filter(|r| !remove.contains(&r.name))
        .cloned()
        .collect();
    for r in add {
        match pool.iter_mut().find(|p| p.name == r.name) {
            Some(p) => p.version = r.version,
            None => pool.push(r),
        }
    }
    Ok(pool)
}

fn show_pool(printer: Printer, task: &TaskView) -> Result<()> {
    printer.show(task, |t| {
        let rows = t
            .spec
            .pool
            .iter()
            .map(|r| {
                vec![
                    r.name.clone(),
                    match r.version {
                        0 => "latest".into(),
                        v => v.to_string(),
                    },
                ]
            })
            .collect();
        rows_table(&["skill", "version"], &[], rows)
    })
}

async fn task_with_controller(client: &mut crate::client::Client, name: &str) -> Result<TaskView> {
    let task = call(
        format!("getting task {name:?}"),
        client
            .tasks
            .get_task(pb::GetTaskRequest { name: name.into() }),
    )
    .await?;
    let mut view = TaskView::from(task);
    if view.controller_version > 0 {
        let c = call(
            format!("getting the controller of task {name:?}"),
            client.tasks.get_controller(pb::GetControllerRequest {
                task: name.into(),
                version: 0,
            }),
        )
        .await?;
        view.controller = Some(c.into());
    }
    Ok(view)
}

#[cfg(test)]
mod tests {
    use super::super::task_spec::parse_skill_ref;
    use super::*;

    #[test]
    fn pool_edits_remove_add_and_repin() {
        let r = |s: &str| parse_skill_ref(s).unwrap();
        let current = vec![r("a"), r("b"), r("c@1")];
        let got = edited_pool(&current, vec![], vec![r("c@2"), r("d")], &["a".into()]).unwrap();
        assert_eq!(got, vec![r("b"), r("c@2"), r("d")]);
        assert!(edited_pool(&current, vec![], vec![], &["z".into()]).is_err());
        assert_eq!(
            edited_pool(&current, vec![r("x")], vec![], &[]).unwrap(),
            vec![r("x")]
        );
    }
}
