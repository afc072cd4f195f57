//! `firl fit`: a local fit from a demonstrations file (`--demos`), or fit jobs on a server
//! (`start|watch|cancel|list`, watched with a progress bar).

use super::output::{
    Failure, Printer, call, fields_table, or_dash, progress_bar, rows_table, time,
};
use super::remote::{RemoteArgs, block_on};
use super::report::report_fields;
use crate::api::v1 as pb;
use crate::client::Client;
use crate::demo::{self, DemoFile};
use crate::env::Action;
use crate::learn::firl::FitQuality;
use crate::policy::Skill;
use anyhow::Result;
use clap::{Args, Subcommand};
use serde::Serialize;
use std::path::PathBuf;

#[derive(Subcommand, Debug)]
pub enum FitServerCommand {
    /// Start a fit of a task from its stored demonstrations (prints the queued job, or with
    /// --watch follows it to its end).
    Start {
        task: String,
        /// Follow the job to its end, as `fit watch` does.
        #[arg(long)]
        watch: bool,
        /// Make the controller live even when the quality gate refuses it (its report says
        /// it was forced).
        #[arg(long)]
        force: bool,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Follow a job to its end: a progress bar of epochs (with --json one JSON line per
    /// update); exit code 4 if it ends FAILED or CANCELLED.
    Watch {
        job: String,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Cancel a job (a running fit stops at its next epoch; a finished job is unchanged).
    Cancel {
        job: String,
        #[command(flatten)]
        remote: RemoteArgs,
    },
    /// Fit jobs, oldest first.
    List {
        /// Only this task's jobs.
        #[arg(long)]
        task: Option<String>,
        #[command(flatten)]
        remote: RemoteArgs,
    },
}

/// `--json` form of a fit job; `state` is one of queued, running, succeeded, failed,
/// cancelled.
#[derive(Serialize, Debug)]
pub struct JobView {
    pub id: String,
    pub task: String,
    pub state: String,
    pub epoch: u32,
    pub loss: f64,
    /// Set when the job succeeded.
    pub controller_version: u32,
    pub error: String,
    /// "user" or "auto-refit".
    pub trigger: String,
    pub created: Option<String>,
    pub finished: Option<String>,
    /// Started with --force.
    pub force: bool,
    /// The fit report once the fit ran (the new controller's, or the refused one's).
    pub report: Option<FitQuality>,
}

pub fn state_name(state: i32) -> String {
    match pb::JobState::try_from(state) {
        Ok(s) => s
            .as_str_name()
            .trim_start_matches("JOB_STATE_")
            .to_lowercase(),
        Err(_) => format!("unknown ({state})"),
    }
}

impl From<pb::Job> for JobView {
    fn from(j: pb::Job) -> JobView {
        JobView {
            id: j.id,
            task: j.task,
            state: state_name(j.state),
            epoch: j.epoch,
            loss: j.loss,
            controller_version: j.controller_version,
            error: j.error,
            trigger: j.trigger,
            created: time(j.created.as_ref()),
            finished: time(j.finished.as_ref()),
            force: j.force,
            report: j.report.map(FitQuality::from),
        }
    }
}

fn jobs_table(jobs: &[JobView]) -> comfy_table::Table {
    let rows = jobs
        .iter()
        .map(|j| {
            vec![
                j.id.clone(),
                j.task.clone(),
                j.state.clone(),
                j.trigger.clone(),
                j.epoch.to_string(),
                format!("{:.3e}", j.loss),
                match j.controller_version {
                    0 => "-".into(),
                    v => v.to_string(),
                },
                or_dash(j.finished.clone()),
                or_dash(Some(j.error.clone())),
            ]
        })
        .collect();
    let headers = [
        "id",
        "task",
        "state",
        "trigger",
        "epoch",
        "loss",
        "controller",
        "finished",
        "error",
    ];
    rows_table(&headers, &["id", "epoch", "loss", "controller"], rows)
}

fn job_table(j: &JobView) -> comfy_table::Table {
    let mut fields = vec![
        ("job", j.id.clone()),
        ("task", j.task.clone()),
        ("state", j.state.clone()),
        ("trigger", j.trigger.clone()),
        ("epoch", j.epoch.to_string()),
        ("loss", format!("{:.3e}", j.loss)),
        (
            "controller",
            match j.controller_version {
                0 => "-".into(),
                v => format!("version {v}"),
            },
        ),
        ("error", or_dash(Some(j.error.clone()))),
        ("created", or_dash(j.created.clone())),
        ("finished", or_dash(j.finished.clone())),
    ];
    if j.force {
        fields.push(("force", "true".into()));
    }
    if let Some(r) = &j.report {
        fields.extend(report_fields(r));
    }
    fields_table(fields)
}

/// Follows job `id` to its end; a job that ends otherwise than SUCCEEDED is a
/// [`Failure::JobDidNotSucceed`].
async fn watch(client: &mut Client, printer: Printer, id: &str) -> Result<()> {
    let job = call(
        format!("getting job {id:?}"),
        client.fits.get_job(pb::GetJobRequest { id: id.into() }),
    )
    .await?;
    // The bar's length is the task's epoch budget; a fit that converges ends before it.
    let max_epochs = match client
        .tasks
        .get_task(pb::GetTaskRequest {
            name: job.task.clone(),
        })
        .await
    {
        Ok(t) => t
            .into_inner()
            .spec
            .and_then(|s| s.fit)
            .map_or(0, |f| f.max_epochs),
        Err(_) => 0,
    };
    let bar = progress_bar(
        printer,
        u64::from(max_epochs.max(1)),
        "fitting {bar:40} epoch {pos}/{len} {msg}",
    );
    let mut stream = call(
        format!("watching job {id:?}"),
        client.fits.watch_job(pb::GetJobRequest { id: id.into() }),
    )
    .await?;
    let mut last = job;
    loop {
        let update = match stream.message().await {
            Ok(Some(u)) => u,
            Ok(None) => break,
            Err(status) => {
                bar.finish_and_clear();
                return Err(Failure::from_status(format!("watching job {id:?}"), status).into());
            }
        };
        bar.set_position(u64::from(update.epoch));
        bar.set_message(format!(
            "{} loss {:.3e}",
            state_name(update.state),
            update.loss
        ));
        if printer.json {
            printer.line(&JobView::from(update.clone()), String::new)?;
        }
        last = update;
    }
    bar.finish_and_clear();
    let view = JobView::from(last);
    if !printer.json {
        println!("{}", job_table(&view).trim_fmt());
    }
    if view.state != "succeeded" {
        return Err(Failure::JobDidNotSucceed {
            id: view.id,
            task: view.task,
            state: view.state.to_uppercase(),
            error: view.error,
        }
        .into());
    }
    Ok(())
}

pub fn run(cmd: FitServerCommand) -> Result<()> {
    block_on(async move {
        match cmd {
            FitServerCommand::Start {
                task,
                watch: follow,
                force,
                remote,
            } => {
                let printer = remote.printer();
                let mut client = remote.client().await?;
                let job = call(
                    format!("starting a fit of task {task:?}"),
                    client.fits.start_fit(pb::StartFitRequest { task, force }),
                )
                .await?;
                if follow {
                    return watch(&mut client, printer, &job.id).await;
                }
                printer.show(&JobView::from(job), job_table)
            }
            FitServerCommand::Watch { job, remote } => {
                let mut client = remote.client().await?;
                watch(&mut client, remote.printer(), &job).await
            }
            FitServerCommand::Cancel { job, remote } => {
                let mut client = remote.client().await?;
                let j = call(
                    format!("cancelling job {job:?}"),
                    client.fits.cancel_job(pb::CancelJobRequest { id: job }),
                )
                .await?;
                remote.printer().show(&JobView::from(j), job_table)
            }
            FitServerCommand::List { task, remote } => {
                let mut client = remote.client().await?;
                let reply = call(
                    "listing jobs",
                    client.fits.list_jobs(pb::ListJobsRequest {
                        task: task.unwrap_or_default(),
                    }),
                )
                .await?;
                let jobs: Vec<JobView> = reply.jobs.into_iter().map(JobView::from).collect();
                remote.printer().show(jobs.as_slice(), jobs_table)
            }
        }
    })
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum FitInput {
    /// The task's minimal observation s^m (target doors' open flags).
    Minimal,
    /// The full 147-value observation.
    Full,
    /// Features chosen automatically from the named feature vector.
    Auto,
}

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum FitLoss {
    /// L: every step weighs 1.
    Plain,
    /// L': each step weighs its reward (the paper's reward-augmented loss).
    Reward,
    /// max(r, 0) per step.
    PositiveReward,
    /// Discounted return to go (gamma 0.9) per step.
    ReturnToGo,
}

/// `firl fit`: a local fit (`--demos …`) or a server's fit jobs (`fit start|watch|cancel|list`).
#[derive(Args, Debug)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct FitCommand {
    #[command(subcommand)]
    pub server: Option<FitServerCommand>,
    #[command(flatten)]
    pub local: Option<FitArgs>,
}

#[derive(Args, Debug)]
pub struct FitArgs {
    /// Demonstrations (firl-demos JSON, e.g. from `firl demo record`).
    #[arg(long)]
    pub demos: PathBuf,
    /// The six colour skills: a pool built into firl (memoryless, door-memory,
    /// unseen-cells) or a folder of packages.
    #[arg(long, default_value = crate::learn::skill_pool::SkillPool::MEMORYLESS)]
    pub skills: crate::learn::skill_pool::SkillPool,
    #[arg(long, value_enum, default_value = "minimal")]
    pub input: FitInput,
    #[arg(long, value_enum, default_value = "reward")]
    pub loss: FitLoss,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Then play this many episodes of the demos' task (held-out seeds) and print success.
    #[arg(long, default_value_t = 0)]
    pub eval_episodes: usize,
}

fn run_local(args: FitArgs) -> Result<()> {
    use crate::learn::firl::{self, FirlOptions, InputChoice, StepWeighting};
    let file: DemoFile = DemoFile::load(&args.demos)?;
    let pool = args.skills.load()?;
    let refs: Vec<&Skill> = pool.iter().collect();
    let mut opts = FirlOptions {
        input: match args.input {
            FitInput::Minimal => InputChoice::Minimal,
            FitInput::Full => InputChoice::Full,
            FitInput::Auto => InputChoice::Automatic { max_features: 4 },
        },
        weighting: match args.loss {
            FitLoss::Plain => StepWeighting::Uniform,
            FitLoss::Reward => StepWeighting::Reward,
            FitLoss::PositiveReward => StepWeighting::PositiveReward,
            FitLoss::ReturnToGo => StepWeighting::ReturnToGo { gamma: 0.9 },
        },
        ..FirlOptions::default()
    };
    opts.fit.seed = args.seed;
    let steps: Vec<&[demo::DemoStep]> = file
        .demonstrations
        .iter()
        .map(|d| d.steps.as_slice())
        .collect();
    let table = firl::match_table(&refs, &steps, &opts.fit)?;
    println!("step  action   reward  matching skills");
    let mut t = 0;
    for (d, demo) in file.demonstrations.iter().enumerate() {
        for (k, step) in demo.steps.iter().enumerate() {
            let names: Vec<&str> = (0..table.skills)
                .filter(|&i| table.is_match(t, i))
                .map(|i| pool[i].name())
                .collect();
            let action = step
                .action
                .discrete()
                .and_then(Action::from_index)
                .map_or("?", |a| a.name());
            println!(
                "{d}:{k:<3} {action:<8} {:>6.1}  {}",
                step.reward,
                names.join(" ")
            );
            t += 1;
        }
    }
    let model = firl::fit_model(&refs, &steps, &opts)?;
    if let Some(sel) = &model.selection {
        println!(
            "selected features: {:?} (conflicts {}, groups {})",
            sel.names, sel.conflicts, sel.groups
        );
    }
    let r = &model.report;
    println!(
        "fit: {} epochs, final loss {:.3e} ({}), matched {:.1}% of steps, decisive {:.1}%, skill coverage {:.1}%, {:.1} ms",
        r.epochs,
        r.final_loss,
        r.stop_reason,
        100.0 * r.matched_fraction,
        100.0 * r.decisive_accuracy,
        100.0 * model.coverage,
        r.wall_ms
    );
    if args.eval_episodes > 0 {
        let mut agent = firl::FirlAgent::new(refs, &model, firl::Selection::Greedy, args.seed);
        let res = crate::learn::eval::evaluate(
            &mut agent,
            &file.task,
            args.eval_episodes,
            crate::reproduce::held_out_seed(args.seed),
        );
        println!(
            "eval: success {:.1}% over {} held-out episodes, mean return {:.3}, mean length {:.2}; failures: {} timeouts, {} wrong doors",
            100.0 * res.success_rate,
            res.episodes,
            res.mean_return,
            res.mean_length,
            res.timeouts,
            res.wrong_doors
        );
    }
    Ok(())
}

/// `firl fit`: the local fit, or the server command.
pub fn run_command(cmd: FitCommand) -> Result<()> {
    match cmd {
        FitCommand {
            server: Some(cmd), ..
        } => run(cmd),
        FitCommand {
            local: Some(args), ..
        } => run_local(args),
        FitCommand { .. } => unreachable!("clap requires --demos or a subcommand"),
    }
}
