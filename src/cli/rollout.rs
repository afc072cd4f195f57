//! `firl task stats|promote|rollback|rollout|report-episode`: outcomes and safe promotion
//! over gRPC (docs/service.md "Outcomes and rollout").

use super::output::{call, fields_table, rows_table};
use super::remote::{RemoteArgs, usage};
use super::task_spec::{RolloutJson, RolloutModeJson};
pub use super::task_view::{DecisionView, StatsView};
use crate::api::v1 as pb;
use anyhow::Result;
use clap::{Args, Subcommand};
use serde::Serialize;

/// Rollout flags of `task create` and `task rollout`; absent ones take the server's defaults.
#[derive(Args, Debug, Clone, Default)]
pub struct RolloutFlags {
    /// How new controller versions go live (`task create`: default immediate; `task
    /// rollout`: required).
    #[arg(long = "rollout", value_enum)]
    pub mode: Option<RolloutModeJson>,
    /// Canary: the share of new episodes that act with the candidate, in (0, 1] [server
    /// default: 0.1].
    #[arg(long)]
    pub canary_share: Option<f64>,
    /// Canary: episodes the candidate and the live version each need before the rule looks
    /// [server default: 30].
    #[arg(long)]
    pub min_episodes: Option<u32>,
    /// Canary: the candidate's episode budget; still undecided there, it is rolled back
    /// [server default: 1000].
    #[arg(long)]
    pub max_episodes: Option<u32>,
    /// Canary: how far below the live success rate the candidate may be and count as not
    /// worse, in rate points [server default: 0.05].
    #[arg(long)]
    pub margin: Option<f64>,
}

impl RolloutFlags {
    pub fn policy(&self) -> RolloutJson {
        RolloutJson {
            mode: self.mode.unwrap_or_default(),
            canary_share: self.canary_share,
            min_episodes: self.min_episodes,
            max_episodes: self.max_episodes,
            margin: self.margin,
        }
    }
}

#[derive(Subcommand, Debug)]
pub enum RolloutCommand {
    /// Every controller version of a task: its role and how its episodes ended.
    Stats {
        task: String,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Make a controller version live (default: the candidate).
    Promote {
        task: String,
        #[arg(long, default_value_t = 0)]
        version: u32,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Reject the candidate; with no candidate, make an earlier version live again (--to).
    Rollback {
        task: String,
        #[arg(long = "to", default_value_t = 0)]
        to_version: u32,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Replace a task's rollout policy.
    Rollout {
        task: String,
        #[command(flatten)]
        flags: RolloutFlags,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Count how an episode ended for the controller version that acted (what ActStream's
    /// episode_end does for streaming clients).
    ReportEpisode {
        task: String,
        /// The version that acted (the controller_version `firl act` printed).
        #[arg(long)]
        controller_version: u32,
        /// The episode's id; a retry with the same id is not counted again.
        #[arg(long)]
        episode_id: String,
        #[arg(long)]
        success: bool,
        #[arg(long, allow_negative_numbers = true)]
        total_return: f64,
        #[arg(long)]
        steps: u32,
        #[command(flatten)]
        remote: RemoteArgs,
    },
}

#[derive(Serialize, Debug)]
struct VersionView {
    version: u32,
    role: String,
    stats: StatsView,
}

#[derive(Serialize, Debug)]
struct ReportView {
    recorded: bool,
    stats: StatsView,
}

fn stats_table(versions: &[VersionView]) -> comfy_table::Table {
    let rows = versions
        .iter()
        .map(|v| {
            let s = &v.stats;
            vec![
                v.version.to_string(),
                v.role.clone(),
                s.episodes.to_string(),
                s.successes.to_string(),
                format!("{:.1}%", 100.0 * s.success_rate),
                format!(
                    "{:.1}–{:.1}%",
                    100.0 * s.success_interval[0],
                    100.0 * s.success_interval[1]
                ),
                format!("{:.3}", s.mean_return),
                format!("{:.1}", s.mean_steps),
                match s.shadow_steps {
                    0 => "-".into(),
                    n => format!("{:.1}% of {n}", 100.0 * s.shadow_agreed as f64 / n as f64),
                },
            ]
        })
        .collect();
    rows_table(
        &[
            "version",
            "role",
            "episodes",
            "successes",
            "rate",
            "95%",
            "return",
            "steps",
            "shadow",
        ],
        &[
            "version",
            "episodes",
            "successes",
            "rate",
            "return",
            "steps",
        ],
        rows,
    )
}

// Long (~115 lines): one arm per rollout subcommand, each a call and its printing; kept as
// one table of the subcommands.
pub async fn run(cmd: RolloutCommand) -> Result<()> {
    match cmd {
        RolloutCommand::Stats { task, remote } => {
            let mut client = remote.client().await?;
            let reply = call(
                format!("getting the outcomes of task {task:?}"),
                client
                    .tasks
                    .get_task_stats(pb::GetTaskStatsRequest { task: task.clone() }),
            )
            .await?;
            let versions: Vec<VersionView> = reply
                .versions
                .into_iter()
                .map(|v| VersionView {
                    version: v.version,
                    role: v.role,
                    stats: v.stats.unwrap_or_default().into(),
                })
                .collect();
            remote.printer().show(versions.as_slice(), stats_table)
        }
        RolloutCommand::Promote {
            task,
            version,
            remote,
        } => {
            let mut client = remote.client().await?;
            let t = call(
                format!("promoting a controller of task {task:?}"),
                client
                    .tasks
                    .promote_controller(pb::PromoteControllerRequest { task, version }),
            )
            .await?;
            super::task_view::show_task(&remote, t)
        }
        RolloutCommand::Rollback {
            task,
            to_version,
            remote,
        } => {
            let mut client = remote.client().await?;
            let t = call(
                format!("rolling back a controller of task {task:?}"),
                client
                    .tasks
                    .rollback_controller(pb::RollbackControllerRequest { task, to_version }),
            )
            .await?;
            super::task_view::show_task(&remote, t)
        }
        RolloutCommand::Rollout {
            task,
            flags,
            remote,
        } => {
            if flags.mode.is_none() {
                return Err(usage("--rollout immediate|canary|shadow is required"));
            }
            let mut client = remote.client().await?;
            let t = call(
                format!("setting the rollout of task {task:?}"),
                client.tasks.set_rollout(pb::SetRolloutRequest {
                    task,
                    rollout: Some((&flags.policy()).into()),
                }),
            )
            .await?;
            super::task_view::show_task(&remote, t)
        }
        RolloutCommand::ReportEpisode {
            task,
            controller_version,
            episode_id,
            success,
            total_return,
            steps,
            remote,
        } => {
            let mut client = remote.client().await?;
            let reply = call(
                format!("reporting an episode of task {task:?}"),
                client.acting.report_episode(pb::ReportEpisodeRequest {
                    task,
                    controller_version,
                    episode: Some(pb::EpisodeEnd {
                        episode_id,
                        success,
                        total_return,
                        steps,
                        ..Default::default()
                    }),
                }),
            )
            .await?;
            let view = ReportView {
                recorded: reply.recorded,
                stats: reply.stats.unwrap_or_default().into(),
            };
            remote.printer().show(&view, |v| {
                fields_table(vec![
                    (
                        "recorded",
                        if v.recorded {
                            "yes".into()
                        } else {
                            "no: this episode id was counted already".into()
                        },
                    ),
                    ("outcomes", v.stats.text()),
                ])
            })
        }
    }
}
