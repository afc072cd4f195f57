//! `firl bench fit|service|scale|env|ppo|cluster`: the benchmarks' flags.

use crate::cli::task_args::World;
use anyhow::Result;
use clap::Subcommand;

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// FIRL fit latency from one demonstration (k = 3 and k = 6), skill queries included.
    Fit {
        /// The six colour skills: a pool built into firl (memoryless, door-memory,
        /// unseen-cells) or a folder of packages.
        #[arg(long, default_value = crate::learn::skill_pool::SkillPool::MEMORYLESS)]
        skills: crate::learn::skill_pool::SkillPool,
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 21)]
        repeats: usize,
    },
    /// gRPC latency against an in-process server on loopback, side by side in one run over
    /// a plain connection, with bearer tokens, and with TLS and tokens: Ping (the floor), Act
    /// answered by a canned reply (tonic alone), Act, ActStream, ActBatch per observation,
    /// ActSkill, and Act's throughput with 8 clients beside Ping's; then where the acting
    /// work goes, Act while fits run, Act throughput with 1 and 64 clients, and fit latency.
    Service {
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 2000)]
        requests: usize,
        /// Seconds per throughput measurement.
        #[arg(long, value_parser = super::ranges::positive::<f64>, default_value_t = 2.0)]
        seconds: f64,
    },
    /// Replicas sharing one library through etcd, all on loopback as child processes:
    /// propagation of a new controller from one replica to another's next Act (p50, p99), a
    /// replica killed mid-fit (the job ends once elsewhere), an etcd member and then the whole
    /// etcd killed and restarted under writes (UNAVAILABLE while down, acting from cache,
    /// nothing acknowledged lost), and Act throughput with 1, 2, … replicas. Needs an etcd
    /// 3.4+ binary (--etcd, FIRL_ETCD, or etcd on PATH).
    Cluster {
        #[arg(long, default_value_t = 3)]
        replicas: usize,
        /// etcd members.
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 3)]
        members: usize,
        /// Refits whose propagation is timed.
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 20)]
        updates: usize,
        /// Whole-etcd kill/restart cycles under writes.
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 3)]
        cycles: usize,
        /// Seconds per throughput measurement.
        #[arg(long, value_parser = super::ranges::positive::<f64>, default_value_t = 2.0)]
        seconds: f64,
        /// The etcd binary [default: FIRL_ETCD, else etcd on PATH].
        #[arg(long)]
        etcd: Option<std::path::PathBuf>,
    },
    /// How costs grow with the work, against a `firl serve` child process on loopback: fit
    /// time and Act p50/p99 against pool size (6, 60, 600, 1,024 skills), ListSkills, GetTask,
    /// startup time and server memory against library size (100, 1,000, 10,000 skill
    /// versions beside 1,000 tasks), memory per session and step latency with 10, 100, 1,000
    /// ActStream sessions stepping at once, and upload and fit time with 1, 10, 100
    /// demonstrations. Linux (memory is read from /proc).
    Scale {
        /// Each table's smaller rows only (a smoke test of a minute or two).
        #[arg(long)]
        quick: bool,
    },
    /// Environment steps per second (step, step + observation, reset, vectorised).
    Env {
        #[arg(long, value_parser = super::ranges::count::<usize>, default_value_t = 2_000_000)]
        iters: usize,
        /// A Python with Farama Minigrid (scripts/requirements-golden.txt): then 3 rounds, each a
        /// window of firl's two step + observation rows (5 × --iters steps) and 50,000 steps of
        /// Minigrid's own on the same task (scripts/minigrid_env_bench.py), with each round's
        /// ratios and their median.
        #[arg(long, value_name = "PYTHON")]
        minigrid: Option<std::path::PathBuf>,
    },
    /// PPO training speed in env steps/s. Grid world (default): at Stable-Baselines3's rl-zoo
    /// MiniGrid configuration (MLP 147→64→64 tanh, 8 envs, n_steps 128, batch 64, 10 epochs)
    /// beside firl's own skill-training configuration, one run after the other. Buttons world:
    /// the Gaussian PPO at firl's skill configuration (16 envs × 128 steps, 5 epochs of 8
    /// minibatches, 34→64→64 tanh actor and critic) on PressOne(red).
    Ppo {
        /// Env steps per run.
        #[arg(long, default_value_t = 32_768)]
        steps: u64,
        /// Which world's PPO: the grid world's categorical one (opendoors) or the buttons
        /// world's Gaussian one.
        #[arg(long, value_enum, default_value = "opendoors")]
        world: World,
        /// A Python with Stable-Baselines3 (scripts/sb3_requirements.txt; for opendoors also
        /// minigrid): SB3's PPO is then measured right after, at the same configuration on the
        /// same task (rebuilt in Minigrid, scripts/sb3_ppo_bench.py; the buttons world ported
        /// to Python, scripts/sb3_buttons_bench.py), and the ratio printed.
        #[arg(long, value_name = "PYTHON")]
        sb3: Option<std::path::PathBuf>,
    },
}

pub fn run(cmd: BenchCommand) -> Result<()> {
    match cmd {
        BenchCommand::Fit { skills, repeats } => crate::bench::fit_bench(skills.load()?, repeats),
        BenchCommand::Service { requests, seconds } => {
            crate::bench::service_bench(requests, seconds)
        }
        BenchCommand::Scale { quick } => crate::bench::scale::scale_bench(&match quick {
            true => crate::bench::scale::ScaleBench::quick(),
            false => crate::bench::scale::ScaleBench::full(),
        }),
        BenchCommand::Ppo { steps, world, sb3 } => match world {
            World::Opendoors => crate::bench::grid_ppo_bench(steps, sb3.as_deref()),
            World::Buttons => crate::bench::buttons_ppo_bench(steps, sb3.as_deref()),
        },
        BenchCommand::Cluster {
            replicas,
            members,
            updates,
            cycles,
            seconds,
            etcd,
        } => crate::bench::cluster::cluster_bench(&crate::bench::cluster::ClusterBench {
            replicas,
            members,
            updates,
            cycles,
            seconds,
            etcd,
        }),
        BenchCommand::Env { iters, minigrid } => {
            crate::bench::print_env_bench(iters, minigrid.as_deref())
        }
    }
}
