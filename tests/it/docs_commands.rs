//! Every shell command README.md and docs/*.md show is planned here, and every one that can run
//! in CI runs here: as written when it is quick, else in a registered short form (the same
//! command, subcommand and flags at smaller sizes). A command the docs show that `PLANS` does
//! not plan for fails `every_documented_command_is_planned_and_every_plan_is_documented`,
//! naming its file and line, and so does a plan that matches no documented command, so neither
//! the docs nor the table can drift.
//!
//! What counts as a command (`documented`):
//! - in ```sh, ```bash and ```shell blocks: every line that is not blank or a `#` comment, with
//!   `\` continuations joined and trailing `# comments` cut;
//! - in ```console, ```text and plain ``` blocks: each line after a `$ ` prompt (the lines up to
//!   the next prompt are its output); in plain ``` blocks also lines that start with `firl ` or
//!   `cargo ` (the docs use plain blocks for output too);
//! - in prose: inline code that starts with a program (`firl`, `cargo`, `scripts/`, `curl`, …,
//!   `PROGRAMS`) and carries a flag, or is a `cargo` command. Inline code that is a synopsis
//!   (`[optional]`, `a|b` alternatives, `…`, `<name>` or an upper-case placeholder such as `DIR`,
//!   `FILE`, `S`) cannot run as written and is not a command; the docs show the commands it
//!   sums up concretely elsewhere (they are counted and printed, not planned);
//! - fenced blocks in other languages (python, json) are not shell: each is listed in
//!   `OTHER_BLOCKS` with what checks it, so that an example in another language is a decision
//!   too.
//!
//! How a command runs (`Session`): through `bash -c`, in doc order, in one fresh temporary
//! directory per doc file (the docs' sessions run "from the repository root": the directory
//! links `skills` and `scripts` to the repository's, read only), with `firl` on PATH being this
//! build's binary, `RUST_LOG` and every `FIRL_*` variable of the caller removed, and these
//! rewrites (`Session::rewrite`):
//! - `cargo run --release --` and `target/release/firl` are `firl`, the binary under test;
//! - the loopback addresses the docs name are this test's: 127.0.0.1 or localhost at :50051
//!   (the default), :50061 and :50062 are the file's current server, :50063 (the docs' example
//!   of a server that is not there) a port bound and closed again, :9464 the current server's
//!   metrics endpoint; a `firl serve` listens on port 0 instead (`FIRL_LISTEN=127.0.0.1:0`
//!   covers its default address) and the addresses it logs are used; any other port fails;
//! - `/tmp/` is the session's own `tmp/`;
//! - `{server}` in a short form is the current server's address: a client command that relies
//!   on the default address names it in its short form.
//!
//! The current server is the last `firl serve` the file started (`Plan::Serve`: started,
//! waited for until it logs `firl serving addr=`, stopped with SIGTERM, which must end it with
//! status 0, before the file's next `firl serve` or `firl admin` command, which need a stopped
//! server, and at the end of the file), else a server started in process on 127.0.0.1:0 with a
//! temporary data directory (`ops_cli::Live`). docs/render-and-teach.md's session also gets
//! `layout.json`, the layout docs/worlds.md shows, which its `firl render --layout layout.json`
//! reads.
//!
//! Each command must exit 0 (or with the status a `Plan::Refused` gives, where the doc shows
//! the refusal), and print each of its `expect` strings, which must appear in the output the doc
//! shows for it (a `$ ` command's following lines) or elsewhere in its file; `stdout:X` means
//! the whole of stdout is X (the `; echo $?` lines).
//!
//! `firl bench env|fit|service|scale|ppo` (docs/benchmarks.md) run here in their short forms; this
//! file replaced tests/it/benches.rs, which ran the same forms.

use super::ops_cli::Live;
use std::collections::BTreeMap;
use std::io::BufRead;
use std::path::Path;
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

/// Programs whose inline code spans in prose are commands (with a flag, or `cargo`).
const PROGRAMS: &[&str] = &[
    "cargo ",
    "firl ",
    "target/release/firl",
    "scripts/",
    "curl ",
    "grpcurl ",
    "kubectl ",
    "docker ",
    "valgrind ",
    "clients/python/examples/",
    "python3 ",
    ".venv",
];

/// Fenced blocks whose lines can be shell commands.
const SHELL_BLOCKS: &[&str] = &["sh", "bash", "shell"];
const PROMPT_BLOCKS: &[&str] = &["console", "text", ""];

/// A command's longest run; a command past it fails the test (and is killed).
const COMMAND_TIMEOUT: Duration = Duration::from_secs(240);

#[derive(Debug, Clone, Copy)]
enum Plan {
    /// Quick: runs as the doc writes it.
    AsWritten,
    /// Runs in this form: the same command, subcommand and flags at smaller sizes (or naming
    /// `{server}` where the doc relies on the default address).
    Short(&'static str),
    /// A long-running `firl serve`: started as written, waited for, used by the file's later
    /// commands, stopped.
    Serve,
    /// The doc shows it refused: runs as written and must exit with this status.
    Refused(i32),
    /// Run by other tests of the suite, which must exist: each (file, text it contains).
    Covered(&'static [(&'static str, &'static str)]),
    /// Not run in CI, for this reason.
    NotRunnable(&'static str),
}

struct Planned {
    file: &'static str,
    /// The command as the doc writes it (continuations joined, whitespace collapsed).
    doc: &'static str,
    plan: Plan,
    /// Parts of the output the doc shows that the run must print (`stdout:X`: all of stdout).
    expect: &'static [&'static str],
}

const fn p(file: &'static str, doc: &'static str, plan: Plan) -> Planned {
    Planned {
        file,
        doc,
        plan,
        expect: &[],
    }
}

const fn pe(
    file: &'static str,
    doc: &'static str,
    plan: Plan,
    expect: &'static [&'static str],
) -> Planned {
    Planned {
        file,
        doc,
        plan,
        expect,
    }
}

use Plan::{AsWritten, Covered, NotRunnable, Refused, Serve, Short};

const README: &str = "README.md";
const BENCH: &str = "docs/benchmarks.md";
const FIRL: &str = "docs/firl.md";
const OPS: &str = "docs/operations.md";
const CLI: &str = "docs/operator-cli.md";
const PROOFS: &str = "docs/proofs.md";
const RENDER: &str = "docs/render-and-teach.md";
const SERVICE: &str = "docs/service.md";
const SESSIONS: &str = "docs/sessions.md";
const POOLS: &str = "docs/skill-pools.md";
const WORLDS: &str = "docs/worlds.md";

const THE_SUITE: &str = "the test suite itself (this test is part of it; CI runs `cargo test`)";
const QUICK_REPRODUCE: &[(&str, &str)] = &[(
    "tests/it/reproduce.rs",
    "fn quick_reproduction_writes_every_table_and_firl_succeeds_from_one_demo",
)];
const BUTTONS_REPRODUCE: &[(&str, &str)] = &[(
    "tests/it/reproduce.rs",
    "fn buttons_reproduction_runs_outside_the_repository",
)];
const BENCH_SERVICE: &str = "firl bench service --requests 20 --seconds 0.05";
const BENCH_SERVICE_LINES: &[&str] = &[
    "Ping (gRPC floor, unary)",
    "Act (unary)",
    "ActStream (per step)",
    "Act, canned reply (tonic)",
    "Act, canned reply, 8 concurrent clients",
    "ActBatch (16), per observation",
    "ActSkill (unary)",
    "ratios to the floor",
    "Act throughput,  8 concurrent clients",
    "== bearer tokens ==",
    "== TLS and bearer tokens ==",
    "fit latency",
];

/// Every documented command's plan, by file in doc order.
static PLANS: &[Planned] = &[
    // README.md
    p(README, "cargo run --release -- serve", Serve),
    p(README, "cargo test", NotRunnable(THE_SUITE)),
    pe(
        README,
        "cargo run --release -- quickstart",
        Short("firl quickstart --episodes 3 --server {server}"),
        &["success"],
    ),
    pe(
        README,
        "cargo run --release -- --help",
        AsWritten,
        &["quickstart", "reproduce"],
    ),
    p(
        README,
        "python3 -m venv .venv && .venv/bin/pip install './clients/python[minigrid]'",
        NotRunnable(
            "installs from PyPI (no network in the Rust tests); .ci/run installs the Python \
             client the same way and runs its tests and example",
        ),
    ),
    p(
        README,
        "cargo run --release -- reproduce",
        Covered(QUICK_REPRODUCE),
    ),
    p(
        README,
        "cargo run --release -- reproduce --world buttons",
        Covered(BUTTONS_REPRODUCE),
    ),
    p(
        README,
        "firl demo record --world buttons --episodes 2 --out buttons.json",
        AsWritten,
    ),
    // docs/benchmarks.md
    pe(
        BENCH,
        "cargo run --release -- bench env",
        Short("firl bench env --iters 20000"),
        &[
            "steps/s",
            "tracking nothing (what a Minigrid step computes)",
        ],
    ),
    p(
        BENCH,
        "cargo run --release -- bench env --minigrid .venv/bin/python",
        NotRunnable(
            "needs Minigrid from PyPI (no network in the Rust tests); .ci/run runs \
             `bench env --iters 20000 --minigrid` with the Python client's venv, which has it",
        ),
    ),
    pe(
        BENCH,
        "cargo run --release -- bench ppo",
        Short("firl bench ppo --steps 2048"),
        &["env steps/s"],
    ),
    p(
        BENCH,
        "cargo run --release -- bench ppo --sb3 .venv-sb3/bin/python",
        NotRunnable(
            "needs Stable-Baselines3 and torch from PyPI (no network in the Rust tests); \
             `bench ppo --steps 2048` runs here without --sb3",
        ),
    ),
    pe(
        BENCH,
        "cargo run --release -- bench ppo --world buttons",
        Short("firl bench ppo --world buttons --steps 2048"),
        &["env steps/s", "PressOne(red)"],
    ),
    p(
        BENCH,
        "cargo run --release -- bench ppo --world buttons --sb3 .venv-sb3/bin/python",
        NotRunnable(
            "needs Stable-Baselines3 and torch from PyPI (no network in the Rust tests); \
             `bench ppo --world buttons --steps 2048` runs here without --sb3",
        ),
    ),
    p(
        BENCH,
        "python3 scripts/sb3_buttons_bench.py --check tests/fixtures/buttons_port.json",
        NotRunnable(
            "needs numpy and gymnasium from PyPI (no network in the Rust tests); .ci/run runs \
             it with the Python client's venv, and tests/it/buttons_port.rs checks the fixture",
        ),
    ),
    p(
        BENCH,
        "python3 -m venv .venv-sb3 && .venv-sb3/bin/pip install -r scripts/sb3_requirements.txt minigrid==3.2.0",
        NotRunnable("installs from PyPI (no network in the Rust tests)"),
    ),
    p(
        BENCH,
        "cargo test --release --lib exact_tanh -- --ignored",
        NotRunnable(
            "the exhaustive check over every f32 takes minutes in release; `cargo test` runs \
             its sampled form (matches_glibc_tanhf_on_a_sample_of_every_range)",
        ),
    ),
    p(
        BENCH,
        "valgrind --tool=callgrind target/release/firl bench ppo --steps 2048",
        NotRunnable(
            "valgrind is not on CI and callgrind takes minutes; `bench ppo --steps 2048` runs \
             here without it",
        ),
    ),
    pe(
        BENCH,
        "cargo run --release -- bench fit",
        Short("firl bench fit --repeats 1"),
        &["median", "epochs"],
    ),
    pe(
        BENCH,
        "cargo run --release -- bench service",
        Short(BENCH_SERVICE),
        BENCH_SERVICE_LINES,
    ),
    pe(
        BENCH,
        "cargo run --release -- bench scale",
        Short("firl bench scale --quick"),
        &[
            "== pool size",
            "refit ms",
            "== library size",
            "ListSkills ms",
            "== open sessions",
            "KiB per session",
            "== demonstrations",
            "fit µs per step",
        ],
    ),
    // docs/firl.md
    pe(
        FIRL,
        "cargo run --release -- bench fit",
        Short("firl bench fit --repeats 1"),
        &["epochs"],
    ),
    p(
        FIRL,
        "firl fit start --force",
        NotRunnable(
            "names a flag in prose (no task): the forced fit runs through the server in \
             tests/it/gate.rs",
        ),
    ),
    pe(
        FIRL,
        "firl gate-check --skills memoryless",
        Short("firl gate-check --skills memoryless --doors 3 --demos 1 --episodes 5"),
        &["worst-stage evidence (nats/step)"],
    ),
    p(
        FIRL,
        "firl buttons fit --seed 1291 --indicator threshold",
        AsWritten,
    ),
    p(
        FIRL,
        "cargo test --test firl valves::survey_default_rule -- --ignored --nocapture",
        Covered(&[("tests/it/valves.rs", "fn survey_default_rule")]),
    ),
    p(
        FIRL,
        "cargo run --release -- reproduce",
        Covered(QUICK_REPRODUCE),
    ),
    pe(
        FIRL,
        "firl eval-pool --skills skills/unseen",
        Short("firl eval-pool --skills skills/unseen --episodes 20"),
        &["loops"],
    ),
    pe(
        FIRL,
        "firl eval-pool --planners",
        Short("firl eval-pool --planners --episodes 20"),
        &["loops"],
    ),
    p(
        FIRL,
        "firl reproduce --world buttons",
        Covered(BUTTONS_REPRODUCE),
    ),
    p(
        FIRL,
        "cargo run --release -- reproduce --world buttons",
        Covered(BUTTONS_REPRODUCE),
    ),
    // docs/operations.md
    p(
        OPS,
        "firl serve --store etcd://10.0.0.1:2379,10.0.0.2:2379,10.0.0.3:2379/firl",
        Covered(&[(
            "tests/it/replicas.rs",
            "fn a_fit_whose_replica_is_killed_ends_once_on_another",
        )]),
    ),
    p(
        OPS,
        "firl admin migrate --from firl-data --to etcd://10.0.0.1:2379/firl",
        Covered(&[(
            "tests/it/replicas.rs",
            "fn a_library_migrated_from_sled_serves_the_same_act_answers",
        )]),
    ),
    p(
        OPS,
        "firl admin verify --store etcd://10.0.0.1:2379/firl",
        Covered(&[("tests/it/replicas.rs", "\"verify\", \"--store\"")]),
    ),
    p(
        OPS,
        "firl admin backup --store etcd://10.0.0.1:2379/firl --out library.tar.gz",
        Covered(&[("tests/it/replicas.rs", "\"backup\", \"--store\"")]),
    ),
    p(
        OPS,
        "firl admin rotate-session-key --store etcd://10.0.0.1:2379/firl",
        Covered(&[(
            "tests/it/key_rotation.rs",
            "[\"admin\", \"rotate-session-key\", \"--store\", url]",
        )]),
    ),
    p(
        OPS,
        "kubectl apply -k deploy/k8s-cluster",
        NotRunnable(
            "needs a Kubernetes cluster; .ci/run validates the manifests offline against \
             Kubernetes' schemas and tests/it/deploy.rs checks them against firl serve and etcd",
        ),
    ),
    p(
        BENCH,
        "cargo run --release -- bench cluster",
        Covered(&[(
            "tests/it/replicas.rs",
            "fn firl_bench_cluster_runs_in_a_short_form",
        )]),
    ),
    p(
        OPS,
        "kubectl apply -k deploy/k8s",
        NotRunnable(
            "needs a Kubernetes cluster; .ci/run validates the manifests offline against \
             Kubernetes' schemas and tests/it/deploy.rs checks them against firl serve",
        ),
    ),
    pe(
        OPS,
        "firl token create --role instructor --label teacher",
        AsWritten,
        &["token: firl_", "line:  instructor ", " teacher"],
    ),
    p(
        OPS,
        "firl serve --listen 0.0.0.0:50051",
        Covered(&[(
            "tests/it/access.rs",
            "fn serve_refuses_a_non_loopback_address_without_auth_or_insecure",
        )]),
    ),
    p(
        OPS,
        "firl token create --role instructor --label teacher > teacher.txt",
        AsWritten,
    ),
    p(
        OPS,
        "firl token create --role reader --label dashboard > dashboard.txt",
        AsWritten,
    ),
    p(
        OPS,
        "sed -n 's/^line:  //p' teacher.txt dashboard.txt > tokens",
        AsWritten,
    ),
    p(
        OPS,
        "openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -days 365 -subj \"/CN=firl CA\" -keyout ca.key -out ca.pem",
        AsWritten,
    ),
    p(
        OPS,
        "openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj \"/CN=localhost\" -keyout server.key -out server.csr",
        AsWritten,
    ),
    p(
        OPS,
        "printf \"subjectAltName=DNS:localhost,IP:127.0.0.1\\nextendedKeyUsage=serverAuth\\n\" > server.ext",
        AsWritten,
    ),
    p(
        OPS,
        "openssl x509 -req -in server.csr -CA ca.pem -CAkey ca.key -CAcreateserial -days 365 -extfile server.ext -out server.pem",
        AsWritten,
    ),
    p(
        OPS,
        "openssl req -newkey ec -pkeyopt ec_paramgen_curve:P-256 -nodes -subj \"/CN=client\" -keyout client.key -out client.csr",
        AsWritten,
    ),
    p(
        OPS,
        "printf \"extendedKeyUsage=clientAuth\\n\" > client.ext",
        AsWritten,
    ),
    p(
        OPS,
        "openssl x509 -req -in client.csr -CA ca.pem -CAkey ca.key -CAcreateserial -days 365 -extfile client.ext -out client.pem",
        AsWritten,
    ),
    pe(
        OPS,
        "firl serve --listen 127.0.0.1:50061 --data-dir data --tokens-file tokens --tls-cert server.pem --tls-key server.key --tls-client-ca ca.pem &",
        Serve,
        &[
            "bearer tokens required (health and reflection open) tokens=2",
            "TLS on client_certificates_required=true",
        ],
    ),
    pe(
        OPS,
        "firl health --server https://127.0.0.1:50061 --ca ca.pem --cert client.pem --key client.key",
        AsWritten,
        &["stdout:SERVING"],
    ),
    pe(
        OPS,
        "FIRL_TOKEN=$(sed -n 's/^token: //p' dashboard.txt) firl quickstart --server https://localhost:50061 --ca ca.pem --cert client.pem --key client.key --episodes 5",
        Refused(1),
        &[
            "recorded an instructor demonstration: 14 steps, return 3",
            "error: creating the task: PERMISSION_DENIED: /firl.v1.Tasks/CreateTask needs role instructor or above; token \"dashboard\" has role reader",
        ],
    ),
    pe(
        OPS,
        "FIRL_TOKEN=$(sed -n 's/^token: //p' teacher.txt) firl quickstart --server https://localhost:50061 --ca ca.pem --cert client.pem --key client.key --episodes 5",
        AsWritten,
        &[
            "created task \"opendoors-red-blue-yellow\" over the six built-in skills",
            "success: 5/5 held-out episodes (100.0%)",
        ],
    ),
    p(
        OPS,
        "docker run --rm firl token create --role operator",
        NotRunnable(
            "needs docker and an image built from deploy/Dockerfile; `firl token create` runs \
             here and tests/it/deploy.rs checks the Dockerfile's configuration",
        ),
    ),
    p(OPS, "firl serve --metrics-listen 127.0.0.1:9464", Serve),
    pe(
        OPS,
        "firl quickstart --episodes 3",
        Short("firl quickstart --episodes 3 --server {server}"),
        &["uploaded demonstration 1 (14 steps)"],
    ),
    pe(
        OPS,
        "curl -s 127.0.0.1:9464/metrics",
        AsWritten,
        &[
            "firl_fits_total{state=\"SUCCEEDED\"} 1",
            "firl_grpc_server_handled_total{grpc_code=\"OK\",grpc_method=\"CreateTask\",grpc_service=\"firl.v1.Tasks\"} 1",
            "firl_task_pool_size{task=\"opendoors-red-blue-yellow\"} 6",
            "firl_blobs 6",
        ],
    ),
    pe(
        OPS,
        "firl admin backup --data-dir firl-data --out firl-backup.tar.gz",
        AsWritten,
        &[
            "firl admin backup firl-data → firl-backup.tar.gz",
            "schema version                   3",
            "tree controllers                 1 records",
            "tree skills                      6 records",
            "blobs                            6",
        ],
    ),
    pe(
        OPS,
        "firl admin restore --from firl-backup.tar.gz --data-dir firl-data-restored",
        AsWritten,
        &[
            "firl admin restore firl-backup.tar.gz → firl-data-restored",
            "checked 6 blobs and 17 records (skill 6, skill version 6, task 1, demonstration 1, controller 1, job 1, outcome 1)",
            "no problems found",
        ],
    ),
    p(OPS, "firl serve --data-dir firl-data-restored", Serve),
    // docs/operator-cli.md: the session, as written against its own `firl serve`.
    p(
        CLI,
        "firl serve --listen 127.0.0.1:50062 --data-dir /tmp/firl-ops &",
        Serve,
    ),
    pe(
        CLI,
        "firl task create doors --auto-refit --description \"red, then blue, then yellow\" --server 127.0.0.1:50062",
        AsWritten,
        &[
            "name:         doors",
            "pool:         open-red,open-green,open-blue,open-purple,open-yellow,open-grey",
            "auto-refit:   true",
            "controller:   0",
        ],
    ),
    p(
        CLI,
        "firl demo record --order red,blue,yellow --seed 2000000000 --out demo.json",
        AsWritten,
    ),
    pe(
        CLI,
        "firl demo upload doors demo.json --server 127.0.0.1:50062",
        AsWritten,
        &["doors     19       3  instructor-bfs demonstration, episode seed 2000000000"],
    ),
    pe(
        CLI,
        "firl fit start doors --watch --server 127.0.0.1:50062",
        AsWritten,
        &[
            "state:        succeeded",
            "epoch:        177",
            "controller:   version 1",
        ],
    ),
    pe(
        CLI,
        "firl train-skill --color red --init skills/unseen/red --door-memory --unseen-cells --out red-v2 --steps 4096 --eval-every 4096 --val-episodes 20 --eval-episodes 200 --lr 1e-5 --seed 1 --quiet",
        AsWritten,
        &[
            "open-red: 4096 env steps in",
            "greedy success 98.5% over 200 fresh episodes, mean return 0.985, mean length 7.06; wrote red-v2",
        ],
    ),
    pe(
        CLI,
        "firl skill put red-v2 --server 127.0.0.1:50062",
        AsWritten,
        &["version:        2", "network:        175-996-64-64-7 tanh"],
    ),
    pe(
        CLI,
        "firl fit list --task doors --server 127.0.0.1:50062",
        AsWritten,
        &[" 1  doors  succeeded  user          177  9.969e-5           1"],
    ),
    pe(
        CLI,
        "firl fit watch 2 --server 127.0.0.1:50062",
        AsWritten,
        &[
            "state:        succeeded",
            "trigger:      auto-refit",
            "controller:   version 2",
        ],
    ),
    pe(
        CLI,
        "firl task show doors --server 127.0.0.1:50062",
        AsWritten,
        &[
            "controller:   2",
            "fitted:       job 2: loss 9.969e-5, 100.0% of steps matched, 177 epochs, against open-red@2,open-green@1,open-blue@1,open-purple@1,open-yellow@1,open-grey@1",
        ],
    ),
    p(
        CLI,
        "jq -c '.demonstrations[0].steps[0]' demo.json > step.json",
        AsWritten,
    ),
    pe(
        CLI,
        "firl act doors step.json --server 127.0.0.1:50062",
        AsWritten,
        &[
            "action:      2 (forward)",
            "skill:       open-red version 2",
            "controller:  doors version 2",
            "weights:     0.984 0.011 0.016 0.011 0.012 0.011",
        ],
    ),
    pe(
        CLI,
        "firl skill show open-reed --server 127.0.0.1:50062; echo $?",
        AsWritten,
        &[
            "error: getting skill \"open-reed\": NOT_FOUND: name: no skill named \"open-reed\"",
            "stdout:1",
        ],
    ),
    pe(
        CLI,
        "firl task list --server 127.0.0.1:50063; echo $?",
        AsWritten,
        &[
            "transport error: tcp connect error: Connection refused (os error 111)",
            "stdout:3",
        ],
    ),
    p(
        CLI,
        "firl fit --demos",
        NotRunnable(
            "names the command in prose (no file); `firl fit --demos demos.json` runs outside \
             the repository in tests/it/ops_session.rs",
        ),
    ),
    p(
        CLI,
        "firl reproduce --world buttons",
        Covered(BUTTONS_REPRODUCE),
    ),
    // docs/proofs.md
    p(
        PROOFS,
        "cargo test --test firl crash:: -- --nocapture",
        Covered(&[(
            "tests/it/crash.rs",
            "fn acknowledged_writes_survive_sigkill",
        )]),
    ),
    p(
        PROOFS,
        "cargo test --test firl model:: -- --nocapture",
        Covered(&[("tests/it/model.rs", "proptest")]),
    ),
    p(
        PROOFS,
        "cargo test --test firl store_format:: -- --nocapture",
        Covered(&[("tests/it/store_format/mod.rs", "#[test]")]),
    ),
    p(
        PROOFS,
        "cargo test --test firl store_layout::",
        Covered(&[(
            "tests/it/store_layout.rs",
            "fn every_trees_keys_stay_where_they_are",
        )]),
    ),
    p(
        PROOFS,
        "firl quickstart --episodes 3",
        Short("firl quickstart --episodes 3 --server {server}"),
    ),
    p(
        PROOFS,
        "cargo test --test firl decoders::",
        Covered(&[("tests/it/decoders.rs", "#[test]")]),
    ),
    p(
        PROOFS,
        "cargo install cargo-fuzz --locked",
        NotRunnable(
            "installs a tool from crates.io; .ci/run installs it and runs the fuzz targets; \
             tests/it/decoders.rs replays their corpus",
        ),
    ),
    p(
        PROOFS,
        "cargo fuzz build -s none --release",
        NotRunnable(
            "needs cargo-fuzz and about 9 minutes on 2 cores; .ci/run builds the targets \
             (--dev) and runs each for 15 s",
        ),
    ),
    p(PROOFS, "cargo test", NotRunnable(THE_SUITE)),
    p(
        PROOFS,
        "python3 -m venv .venv-golden && .venv-golden/bin/pip install -r scripts/requirements-golden.txt",
        NotRunnable(
            "installs Minigrid from PyPI; its output, tests/fixtures/minigrid_golden.json, is \
             committed and tests/it/golden.rs replays it",
        ),
    ),
    p(
        PROOFS,
        ".venv-golden/bin/python scripts/minigrid_golden.py --out tests/fixtures/minigrid_golden.json --cases 400 --seed 20261212",
        NotRunnable(
            "needs the virtualenv above and rewrites a committed fixture; tests/it/golden.rs \
             replays the committed one",
        ),
    ),
    // docs/render-and-teach.md
    p(RENDER, "firl serve --data-dir /tmp/firl-gif &", Serve),
    p(
        RENDER,
        "firl quickstart",
        Short("firl quickstart --episodes 3 --server {server}"),
    ),
    pe(
        RENDER,
        "firl render --task opendoors-red-blue-yellow --order red,blue,yellow --seed 5 --out /tmp/agent",
        Short(
            "firl render --task opendoors-red-blue-yellow --order red,blue,yellow --seed 5 --out /tmp/agent --server {server}",
        ),
        &["22 steps", "episode.gif"],
    ),
    p(
        RENDER,
        "cp /tmp/agent/episode.gif docs/episode.gif",
        NotRunnable(
            "a maintainer's step: it replaces the committed docs/episode.gif with the picture \
             the render above made (that render runs here)",
        ),
    ),
    pe(
        RENDER,
        "firl render --instructor --seed 3 --out /tmp/r",
        AsWritten,
        &["episode.gif"],
    ),
    pe(
        RENDER,
        "firl render --skill blue --one-door blue --seed 1 --out /tmp/r",
        AsWritten,
        &["episode.gif"],
    ),
    pe(
        RENDER,
        "firl render --world buttons --instructor --seed 2 --out /tmp/r",
        Short("firl render --world buttons --instructor --seed 2 --out /tmp/r --cell-size 8"),
        &["episode.gif"],
    ),
    pe(
        RENDER,
        "firl render --layout layout.json --actions forward,toggle --out /tmp/r",
        AsWritten,
        &["episode.gif"],
    ),
    p(
        RENDER,
        "firl fit --demos",
        NotRunnable(
            "names the command in prose (no file); `firl fit --demos demos.json` runs in \
             tests/it/ops_session.rs",
        ),
    ),
    p(RENDER, "firl serve --data-dir /tmp/firl-teach &", Serve),
    p(
        RENDER,
        "firl teach --order red,blue --task my-doors --create-task",
        Covered(&[(
            "tests/it/teach.rs",
            "fn a_person_teaches_a_door_in_tmux_and_the_fitted_agent_replays",
        )]),
    ),
    // docs/service.md
    p(
        SERVICE,
        "grpcurl -plaintext 127.0.0.1:50051 list",
        Covered(&[(
            "tests/it/service.rs",
            "fn reflection_lists_every_service_in_v1_and_v1alpha",
        )]),
    ),
    p(
        SERVICE,
        "cargo test --lib rollout::tests::the_rule -- --nocapture",
        Covered(&[(
            "src/service/rollout.rs",
            "fn the_rule_rarely_promotes_a_worse_candidate_and_promotes_an_equal_one",
        )]),
    ),
    pe(
        SERVICE,
        "firl task create doors --rollout canary --canary-share 0.5 --min-episodes 10 --server 127.0.0.1:50062",
        AsWritten,
        &["rollout:      canary: share 0.5, at least 10 episodes each, budget 1000, margin 0.05"],
    ),
    p(
        SERVICE,
        "firl demo record --order red,blue --seed 2000000000 --out demo.json",
        AsWritten,
    ),
    p(
        SERVICE,
        "firl demo upload doors demo.json --server 127.0.0.1:50062",
        AsWritten,
    ),
    p(
        SERVICE,
        "firl fit start doors --watch --server 127.0.0.1:50062",
        AsWritten,
    ),
    pe(
        SERVICE,
        "firl task show doors --server 127.0.0.1:50062",
        AsWritten,
        &[
            "controller:   1",
            "candidate:    2",
            "candidate controller 2 by fit: canary: 50% of new episodes, decided by the rule after 10 episodes each; controller 1 stays live",
        ],
    ),
    p(
        SERVICE,
        "jq -c '.demonstrations[0].steps[0]' demo.json > step.json",
        AsWritten,
    ),
    pe(
        SERVICE,
        "firl act doors step.json --episode-id ep-1 --server 127.0.0.1:50062",
        AsWritten,
        &["controller:  doors version 2"],
    ),
    pe(
        SERVICE,
        "firl task report-episode doors --controller-version 2 --episode-id ep-1 --success --total-return 2 --steps 12 --server 127.0.0.1:50062",
        AsWritten,
        &[
            "recorded:  yes",
            "outcomes:  1/1 successes (100.0%, 95% 20.7–100.0%), mean return 2.000, 12.0 steps",
        ],
    ),
    pe(
        SERVICE,
        "firl task stats doors --server 127.0.0.1:50062",
        AsWritten,
        &[
            "      1  live              0          0    0.0%  0.0–100.0%    0.000    0.0  -",
            "      2  candidate         1          1  100.0%  20.7–100.0%   2.000   12.0  -",
        ],
    ),
    p(
        SERVICE,
        "firl task promote doors --server 127.0.0.1:50062",
        AsWritten,
    ),
    p(
        SERVICE,
        "firl task rollback doors --to 1 --server 127.0.0.1:50062",
        AsWritten,
    ),
    p(
        SERVICE,
        "firl task rollout doors --rollout shadow --server 127.0.0.1:50062",
        AsWritten,
    ),
    p(
        SERVICE,
        "cargo test --test firl -- outcomes rollout --nocapture",
        Covered(&[
            (
                "tests/it/outcomes.rs",
                "fn counts_equal_the_clients_own_over_1200_episodes_with_retries_and_a_restart",
            ),
            (
                "tests/it/rollout.rs",
                "fn canary_promotes_a_better_candidate_and_rolls_back_a_worse_one",
            ),
        ]),
    ),
    p(
        SERVICE,
        "firl task create --learn-from-corrections",
        NotRunnable(
            "names a flag in prose (no task name); tests/it/corrections.rs creates tasks that \
             learn from corrections",
        ),
    ),
    p(
        SERVICE,
        "cargo test --test firl -- corrections --nocapture",
        Covered(&[(
            "tests/it/corrections.rs",
            "fn two_takeovers_correct_a_failing_class_and_the_refit_wins_there",
        )]),
    ),
    // docs/sessions.md
    p(
        SESSIONS,
        "cargo test --lib dead_reckoning -- --nocapture",
        Covered(&[("src/env/dead_reckoning.rs", "#[test]")]),
    ),
    pe(
        SESSIONS,
        "firl serve --builtin-pool memoryless",
        Serve,
        &["memoryless"],
    ),
    // docs/skill-pools.md
    p(
        POOLS,
        "scripts/train_skills.sh",
        NotRunnable(
            "hours of PPO (5M env steps per skill); its output is committed in skills/ and \
             tests/it/learning.rs checks that PPO learns",
        ),
    ),
    pe(
        POOLS,
        "scripts/skill_table.sh",
        AsWritten,
        &[
            "| open-red | 98.3% | 0.983 | 7.38 | 5009408 | 2309 | 4608000, 2158 |",
            "| open-grey | 98.0% | 0.980 | 7.39 | 5009408 | 1644 | 4157440, 1379 |",
        ],
    ),
    pe(
        POOLS,
        "firl eval-pool --planners --episodes 2000",
        Short("firl eval-pool --planners --episodes 20"),
        &["loops"],
    ),
    pe(
        POOLS,
        "firl eval-pool --episodes 2000",
        Short("firl eval-pool --episodes 20"),
        &["loops"],
    ),
    p(
        POOLS,
        "scripts/train_memory_skills.sh",
        NotRunnable(
            "hours of PPO (3M env steps per skill); its output is committed in skills/memory/",
        ),
    ),
    pe(
        POOLS,
        "scripts/skill_table.sh skills/memory",
        AsWritten,
        &["| open-red | 98.9% | 0.989 | 7.18 | 8015872 | 3753 | 6066176, 2892 |"],
    ),
    p(
        POOLS,
        "scripts/train_unseen_skills.sh",
        NotRunnable(
            "hours of PPO (4M env steps per skill); its output is committed in skills/unseen/",
        ),
    ),
    pe(
        POOLS,
        "scripts/skill_table.sh skills/unseen",
        AsWritten,
        &["| open-red | 99.3% | 0.993 | 6.86 | 12025856 | 5137 | 10076160, 4432 |"],
    ),
    // docs/worlds.md
    pe(
        WORLDS,
        "firl env stats --order red,blue,yellow --episodes 10000 --seed 0",
        AsWritten,
        &[
            "optimum success: 98.81% (9881 of 10000 episodes solvable within 28 steps; 118 need more; 1 unsolvable)",
            "optimal length: mean 18.01, median 18, p90 24, p99 29, max 35",
        ],
    ),
    p(
        WORLDS,
        "cargo run --release -- reproduce --world buttons",
        Covered(BUTTONS_REPRODUCE),
    ),
];

/// Fenced blocks in other languages than shell: (file, language, a line of the block, what
/// checks it).
static OTHER_BLOCKS: &[(&str, &str, &str, &str)] = &[
    (
        README,
        "python",
        "client = firl.Client(\"127.0.0.1:50051\")",
        "the Python client's own tests (clients/python/tests) and its Minigrid example, run by \
         .ci/run",
    ),
    (
        SERVICE,
        "python",
        "model = PPO(\"MlpPolicy\", \"CartPole-v1\", seed=0).learn(20_000)",
        "needs torch and Stable-Baselines3; scripts/sb3_fixtures.py made tests/fixtures/sb3/ \
         this way and tests/it/sb3.rs uploads them through PutSkill",
    ),
    (
        WORLDS,
        "python",
        "def remember(memory, image, pos, d):",
        "a recipe, not a program: tests/it/golden.rs applies it to every recorded Minigrid step",
    ),
    (
        WORLDS,
        "python",
        "def explore(seen, image, pos, d, size):",
        "a recipe, not a program: tests/it/golden.rs applies it to every recorded Minigrid step",
    ),
    (
        WORLDS,
        "json",
        "\"doors\": [{\"pos\": [3, 3], \"color\": \"red\", \"state\": \"closed\"}],",
        "a layout: docs/render-and-teach.md's session renders it (`firl render --layout \
         layout.json`)",
    ),
];

/// A command found in a doc.
#[derive(Debug, Clone)]
struct DocCommand {
    file: String,
    line: usize,
    text: String,
    /// The output the doc shows for it (a `$ ` command's following lines).
    output: Vec<String>,
}

#[derive(Default)]
struct Found {
    commands: Vec<DocCommand>,
    /// Inline synopses (not commands), as `file:line: text`.
    synopses: Vec<String>,
    /// Other fenced blocks: (file, line, language, body).
    other_blocks: Vec<(String, usize, String, String)>,
}

fn doc_files() -> Vec<String> {
    let mut files = vec![README.to_string()];
    let mut docs: Vec<String> = std::fs::read_dir(Path::new(ROOT).join("docs"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".md"))
        .map(|n| format!("docs/{n}"))
        .collect();
    docs.sort();
    files.extend(docs);
    files
}

/// Cuts a trailing ` # comment` outside quotes.
fn cut_comment(line: &str) -> &str {
    let (mut single, mut double) = (false, false);
    let mut prev = ' ';
    for (i, c) in line.char_indices() {
        match c {
            '\'' if !double => single = !single,
            '"' if !single => double = !double,
            '#' if !single && !double && prev.is_whitespace() => return line[..i].trim_end(),
            _ => {}
        }
        prev = c;
    }
    line.trim_end()
}

/// A synopsis, not a command: optional parts, alternatives, elisions or placeholders.
fn is_synopsis(span: &str) -> bool {
    if ["[", "|", "…", "...", "<"].iter().any(|m| span.contains(m)) {
        return true;
    }
    span.split_whitespace().any(|token| {
        token.split(['/', ',', '=']).any(|piece| {
            !piece.is_empty() && piece.chars().all(|c| c.is_ascii_uppercase() || c == '_')
        })
    })
}

fn collapse(s: &str) -> String {
    s.split_whitespace().collect::<Vec<_>>().join(" ")
}

fn extract(file: &str, text: &str, found: &mut Found) {
    let lines: Vec<&str> = text.lines().collect();
    // Prose with fenced lines blanked, for the inline spans.
    let mut prose: Vec<&str> = Vec::with_capacity(lines.len());
    let mut block: Option<(String, usize, Vec<&str>)> = None;
    let mut i = 0;
    while i < lines.len() {
        let line = lines[i];
        let trimmed = line.trim_start();
        if let Some(rest) = trimmed.strip_prefix("```") {
            prose.push("");
            match block.take() {
                None => block = Some((rest.trim().to_string(), i + 1, Vec::new())),
                Some((lang, start, body)) => {
                    if !SHELL_BLOCKS.contains(&lang.as_str())
                        && !PROMPT_BLOCKS.contains(&lang.as_str())
                    {
                        found
                            .other_blocks
                            .push((file.to_string(), start, lang, body.join("\n")));
                    }
                }
            }
            i += 1;
            continue;
        }
        let Some((lang, _, body)) = block.as_mut() else {
            prose.push(line);
            i += 1;
            continue;
        };
        prose.push("");
        body.push(line);
        let s = line.trim();
        let shell = SHELL_BLOCKS.contains(&lang.as_str());
        let bare = (shell && !s.is_empty() && !s.starts_with('#'))
            || (lang.is_empty() && (s.starts_with("firl ") || s.starts_with("cargo ")));
        let command = match s.strip_prefix("$ ") {
            Some(c) => Some(c),
            None if bare => Some(s),
            None => None,
        };
        let is_code = shell || PROMPT_BLOCKS.contains(&lang.as_str());
        match command {
            Some(c) if is_code => {
                let line_no = i + 1;
                let mut cmd = c.to_string();
                while cmd.trim_end().ends_with('\\') && i + 1 < lines.len() {
                    i += 1;
                    prose.push("");
                    body.push(lines[i]);
                    let t = cmd.trim_end();
                    cmd = format!("{} {}", t[..t.len() - 1].trim_end(), lines[i].trim());
                }
                found.commands.push(DocCommand {
                    file: file.to_string(),
                    line: line_no,
                    text: cut_comment(&cmd).trim().to_string(),
                    output: Vec::new(),
                });
            }
            _ if lang.as_str() == "console" => {
                if let Some(last) = found.commands.last_mut().filter(|c| c.file == file) {
                    last.output.push(line.to_string());
                }
            }
            _ => {}
        }
        i += 1;
    }
    // Inline code in prose: a span does not cross a blank line.
    let prose = prose.join("\n");
    let mut rest = prose.as_str();
    let mut offset = 0;
    while let Some(open) = rest.find('`') {
        let after = &rest[open + 1..];
        let Some(close) = after.find('`') else { break };
        let span = &after[..close];
        let start = offset + open;
        let consumed = open + 1 + close + 1;
        offset += consumed;
        rest = &rest[consumed..];
        if span.contains("\n\n") {
            continue;
        }
        let span = collapse(span);
        let is_command = PROGRAMS.iter().any(|p| span.starts_with(p))
            && (span.starts_with("cargo ") || span.split(' ').any(|t| t.starts_with('-')));
        if !is_command {
            continue;
        }
        let line = prose[..start].matches('\n').count() + 1;
        if is_synopsis(&span) {
            found.synopses.push(format!("{file}:{line}: {span}"));
        } else {
            found.commands.push(DocCommand {
                file: file.to_string(),
                line,
                text: span,
                output: Vec::new(),
            });
        }
    }
}

/// Every command of the docs, in doc order per file (blocks and prose interleaved by line).
fn documented() -> Found {
    let mut found = Found::default();
    for file in doc_files() {
        let text = std::fs::read_to_string(Path::new(ROOT).join(&file)).unwrap();
        let before = found.commands.len();
        extract(&file, &text, &mut found);
        found.commands[before..].sort_by_key(|c| c.line);
    }
    found
}

fn plan_of(c: &DocCommand) -> Option<&'static Planned> {
    PLANS.iter().find(|p| p.file == c.file && p.doc == c.text)
}

/// The doc files that have commands to run, each with its test below.
const RUN_FILES: &[&str] = &[
    README, BENCH, FIRL, OPS, CLI, PROOFS, RENDER, SERVICE, SESSIONS, POOLS, WORLDS,
];

fn runs(plan: Plan) -> bool {
    matches!(plan, AsWritten | Short(_) | Serve | Refused(_))
}

#[test]
fn every_documented_command_is_planned_and_every_plan_is_documented() {
    let found = documented();
    let mut problems = Vec::new();
    let mut counts: BTreeMap<&str, usize> = BTreeMap::new();
    for c in &found.commands {
        let Some(planned) = plan_of(c) else {
            problems.push(format!(
                "{}:{}: `{}` is documented but not planned: add it to PLANS in \
                 tests/it/docs_commands.rs (as written, a short form, covered by a named test, or \
                 not runnable with the reason)",
                c.file, c.line, c.text
            ));
            continue;
        };
        let kind = match planned.plan {
            AsWritten => "as written",
            Short(_) => "short form",
            Serve => "firl serve, started and stopped",
            Refused(_) => "refused as documented",
            Covered(_) => "covered by a named test",
            NotRunnable(_) => "not runnable, with a reason",
        };
        *counts.entry(kind).or_default() += 1;
        let file_text = std::fs::read_to_string(Path::new(ROOT).join(&c.file)).unwrap();
        let shown = if c.output.is_empty() {
            file_text
        } else {
            c.output.join("\n")
        };
        for e in planned.expect {
            let e = e.strip_prefix("stdout:").unwrap_or(e);
            if !shown.contains(e) {
                problems.push(format!(
                    "{}:{}: `{}` expects {e:?}, which the doc does not show",
                    c.file, c.line, c.text
                ));
            }
        }
    }
    for planned in PLANS {
        if !found
            .commands
            .iter()
            .any(|c| c.file == planned.file && c.text == planned.doc)
        {
            problems.push(format!(
                "PLANS has `{}` for {}, which no longer shows it: remove or update the entry",
                planned.doc, planned.file
            ));
        }
        if let Covered(tests) = planned.plan {
            for (path, needle) in tests {
                let text = std::fs::read_to_string(Path::new(ROOT).join(path)).unwrap_or_default();
                if !text.contains(needle) {
                    problems.push(format!(
                        "`{}` ({}) is covered by {path}, which lacks {needle:?}",
                        planned.doc, planned.file
                    ));
                }
                if let Some(module) = path
                    .strip_prefix("tests/it/")
                    .map(|m| m.trim_end_matches("/mod.rs").trim_end_matches(".rs"))
                {
                    let registry = include_str!("mod.rs");
                    if !registry.lines().any(|l| l == format!("mod {module};")) {
                        problems.push(format!("{path} is not registered in tests/it/mod.rs"));
                    }
                }
            }
        }
        if let Short(form) = planned.plan {
            let program = |s: &str| {
                s.replace("cargo run --release -- ", "firl ")
                    .split_whitespace()
                    .take(2)
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            if program(form) != program(planned.doc) {
                problems.push(format!(
                    "short form `{form}` of `{}` is another command",
                    planned.doc
                ));
            }
            // Every flag the doc gives is kept.
            let doc = planned.doc.replace("cargo run --release -- ", "firl ");
            for flag in doc.split_whitespace().filter(|t| t.starts_with("--")) {
                if !form.split_whitespace().any(|t| t == flag) {
                    problems.push(format!(
                        "short form `{form}` of `{}` drops {flag}",
                        planned.doc
                    ));
                }
            }
        }
    }
    for (file, line, lang, body) in &found.other_blocks {
        let listed = OTHER_BLOCKS
            .iter()
            .filter(|(f, l, needle, _)| f == file && l == lang && body.contains(needle))
            .count();
        if listed != 1 {
            problems.push(format!(
                "{file}:{line}: a ```{lang} block is listed {listed} times in OTHER_BLOCKS (once: \
                 with what checks it)"
            ));
        }
    }
    for (file, lang, needle, _) in OTHER_BLOCKS {
        if !found
            .other_blocks
            .iter()
            .any(|(f, _, l, body)| f == file && l == lang && body.contains(needle))
        {
            problems.push(format!(
                "OTHER_BLOCKS lists a ```{lang} block of {file} holding {needle:?}: none does"
            ));
        }
    }
    let with_runs: Vec<&str> = PLANS
        .iter()
        .filter(|p| runs(p.plan))
        .map(|p| p.file)
        .collect();
    for file in doc_files() {
        if with_runs.contains(&file.as_str()) != RUN_FILES.contains(&file.as_str()) {
            problems.push(format!(
                "{file}: RUN_FILES (and a test running it) must list exactly the files with \
                 commands to run"
            ));
        }
    }
    eprintln!(
        "{} documented commands ({}), {} synopses that are not commands:",
        found.commands.len(),
        counts
            .iter()
            .map(|(k, n)| format!("{n} {k}"))
            .collect::<Vec<_>>()
            .join(", "),
        found.synopses.len()
    );
    for c in &found.commands {
        match plan_of(c).map(|p| p.plan) {
            Some(NotRunnable(why)) => {
                eprintln!("  not run {}:{}: `{}`: {why}", c.file, c.line, c.text)
            }
            Some(Covered(tests)) => {
                let by: Vec<&str> = tests
                    .iter()
                    .map(|(path, needle)| needle.strip_prefix("fn ").map_or(*path, |_| *needle))
                    .collect();
                eprintln!(
                    "  covered {}:{}: `{}` by {}",
                    c.file,
                    c.line,
                    c.text,
                    by.join(", ")
                )
            }
            _ => {}
        }
    }
    for s in &found.synopses {
        eprintln!("  synopsis {s}");
    }
    assert!(problems.is_empty(), "{}", problems.join("\n"));
}

/// A `firl serve` a doc started.
struct Served {
    child: Child,
    addr: String,
    metrics: Option<String>,
    log: Arc<Mutex<String>>,
}

/// One doc file's commands, run in order in one directory.
struct Session {
    file: &'static str,
    dir: tempfile::TempDir,
    bin: tempfile::TempDir,
    served: Option<Served>,
    live: Option<Live>,
    closed_port: u16,
}

impl Session {
    fn new(file: &'static str) -> Session {
        let dir = tempfile::tempdir().unwrap();
        std::fs::create_dir(dir.path().join("tmp")).unwrap();
        for linked in ["skills", "scripts"] {
            std::os::unix::fs::symlink(Path::new(ROOT).join(linked), dir.path().join(linked))
                .unwrap();
        }
        if file == RENDER {
            std::fs::write(dir.path().join("layout.json"), worlds_layout()).unwrap();
        }
        let bin = tempfile::tempdir().unwrap();
        std::os::unix::fs::symlink(env!("CARGO_BIN_EXE_firl"), bin.path().join("firl")).unwrap();
        let closed_port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        Session {
            file,
            dir,
            bin,
            served: None,
            live: None,
            closed_port,
        }
    }

    /// The current server's address: the doc's `firl serve`, else one in process.
    fn server(&mut self) -> String {
        if let Some(s) = &self.served {
            return s.addr.clone();
        }
        self.live.get_or_insert_with(Live::start).addr().to_string()
    }

    fn port_of(addr: &str) -> String {
        addr.rsplit(':').next().unwrap().to_string()
    }

    /// The rewrites of the module doc.
    fn rewrite(&mut self, cmd: &str, serving: bool) -> String {
        let mut s = cmd
            .replace("cargo run --release -- ", "firl ")
            .replace("target/release/firl ", "firl ")
            .replace("/tmp/", &format!("{}/tmp/", self.dir.path().display()));
        if s.contains("{server}") {
            let server = self.server();
            s = s.replace("{server}", &server);
        }
        for host in ["127.0.0.1:", "localhost:"] {
            let mut out = String::new();
            let mut rest = s.as_str();
            while let Some(at) = rest.find(host) {
                let after = &rest[at + host.len()..];
                let digits = after.chars().take_while(char::is_ascii_digit).count();
                out.push_str(&rest[..at + host.len()]);
                let port = &after[..digits];
                let mapped = match (port, serving) {
                    ("50051" | "50061" | "50062" | "9464", true) => "0".to_string(),
                    ("50051" | "50061" | "50062", false) => Self::port_of(&self.server()),
                    ("50063", false) => self.closed_port.to_string(),
                    ("9464", false) => {
                        let metrics = self
                            .served
                            .as_ref()
                            .and_then(|s| s.metrics.clone())
                            .unwrap_or_else(|| {
                                panic!("{}: `{cmd}` needs a server with metrics", self.file)
                            });
                        Self::port_of(&metrics)
                    }
                    _ if self.is_test_port(port) => port.to_string(),
                    _ => panic!(
                        "{}: `{cmd}` names {host}{port}, which this test does not map (see the \
                         module doc)",
                        self.file
                    ),
                };
                out.push_str(&mapped);
                rest = &after[digits..];
            }
            out.push_str(rest);
            s = out;
        }
        s
    }

    /// A port this test already put in (a `{server}` substitution).
    fn is_test_port(&self, port: &str) -> bool {
        let served = self.served.as_ref().map(|s| Self::port_of(&s.addr));
        let live = self.live.as_ref().map(|l| Self::port_of(l.addr()));
        Some(port.to_string()) == served || Some(port.to_string()) == live
    }

    fn bash(&self, cmd: &str) -> Command {
        let mut c = Command::new("bash");
        c.arg("-c").arg(cmd).current_dir(self.dir.path());
        let path = std::env::var("PATH").unwrap_or_default();
        c.env("PATH", format!("{}:{path}", self.bin.path().display()));
        c.env_remove("RUST_LOG");
        for (k, _) in std::env::vars() {
            if k.starts_with("FIRL_") {
                c.env_remove(k);
            }
        }
        c
    }

    fn stop(&mut self) {
        if let Some(mut s) = self.served.take() {
            // SIGTERM the moment the log says it serves: the server installs its handlers
            // before it reports SERVING, so this is an ordered shutdown (exit 0). Before, the
            // handler waited for the shutdown future's first poll and docs/render-and-teach.md's
            // `firl serve --data-dir /tmp/firl-teach &` died of the signal here.
            let pid = s.child.id() as i32;
            assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
            let t0 = Instant::now();
            let status = loop {
                if let Some(status) = s.child.try_wait().unwrap() {
                    break status;
                }
                if t0.elapsed() > Duration::from_secs(30) {
                    s.child.kill().unwrap();
                    panic!(
                        "{}: firl serve ran on 30 s after SIGTERM:\n{}",
                        self.file,
                        s.log.lock().unwrap()
                    );
                }
                std::thread::sleep(Duration::from_millis(20));
            };
            assert!(
                status.success(),
                "{}: firl serve ended {status} on SIGTERM:\n{}",
                self.file,
                s.log.lock().unwrap()
            );
        }
    }

    fn serve(&mut self, c: &DocCommand, form: &str, expect: &[&str]) {
        self.stop();
        let cmd = self.rewrite(form, true);
        let cmd = cmd.trim_end().trim_end_matches('&').trim_end();
        assert!(cmd.starts_with("firl serve"), "{cmd}");
        let mut child = self
            .bash(&format!("exec {cmd}"))
            .env("FIRL_LISTEN", "127.0.0.1:0")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let log = Arc::new(Mutex::new(String::new()));
        let (tx, rx) = mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        let sink = log.clone();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr).lines() {
                let Ok(line) = line else { break };
                sink.lock().unwrap().push_str(&format!("{line}\n"));
                let _ = tx.send(line);
            }
        });
        let after = |line: &str, key: &str| {
            line.split(key)
                .nth(1)
                .map(|a| a.split([' ', '/']).next().unwrap().to_string())
        };
        let (mut addr, mut metrics) = (None, None);
        let wants_metrics = cmd.contains("--metrics-listen");
        let t0 = Instant::now();
        let logged_all = |log: &Mutex<String>| {
            let log = log.lock().unwrap();
            expect.iter().all(|e| log.contains(e))
        };
        while addr.is_none() || (wants_metrics && metrics.is_none()) || !logged_all(&log) {
            let left = Duration::from_secs(120).saturating_sub(t0.elapsed());
            match rx.recv_timeout(left) {
                Ok(line) => {
                    metrics = metrics.or_else(|| after(&line, "metrics at http://"));
                    addr = addr.or_else(|| after(&line, "firl serving addr="));
                }
                Err(_) => {
                    let _ = child.kill();
                    panic!(
                        "{}:{}: `{cmd}` did not log its addresses (\"firl serving addr=\", and \
                         \"metrics at\" when asked) and {expect:?}:\n{}",
                        c.file,
                        c.line,
                        log.lock().unwrap()
                    );
                }
            }
        }
        eprintln!(
            "{}:{}: started `{cmd}` in {:.1} s",
            c.file,
            c.line,
            t0.elapsed().as_secs_f64()
        );
        self.served = Some(Served {
            child,
            addr: addr.unwrap(),
            metrics,
            log,
        });
    }

    fn run(&mut self, c: &DocCommand, form: &str, status: i32, expect: &[&str]) {
        if form.starts_with("firl admin") {
            self.stop();
        }
        let cmd = self.rewrite(form, false);
        let t0 = Instant::now();
        let child = self
            .bash(&cmd)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let pid = child.id() as i32;
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(child.wait_with_output());
        });
        let out: Output = match rx.recv_timeout(COMMAND_TIMEOUT) {
            Ok(out) => out.unwrap(),
            Err(_) => {
                unsafe { libc::kill(pid, libc::SIGKILL) };
                panic!(
                    "{}:{}: `{cmd}` ran past {COMMAND_TIMEOUT:?}",
                    c.file, c.line
                );
            }
        };
        let stdout = String::from_utf8_lossy(&out.stdout);
        let stderr = String::from_utf8_lossy(&out.stderr);
        let both = format!("{stdout}\n{stderr}");
        let served_log = self
            .served
            .as_ref()
            .map(|s| s.log.lock().unwrap().clone())
            .unwrap_or_default();
        assert_eq!(
            out.status.code(),
            Some(status),
            "{}:{}: `{cmd}`\nstdout:\n{stdout}\nstderr:\n{stderr}\nserver log:\n{served_log}",
            c.file,
            c.line
        );
        for e in expect {
            let ok = match e.strip_prefix("stdout:") {
                Some(whole) => stdout.trim() == whole,
                None => both.contains(e),
            };
            assert!(
                ok,
                "{}:{}: `{cmd}` printed no {e:?}:\nstdout:\n{stdout}\nstderr:\n{stderr}",
                c.file, c.line
            );
        }
        eprintln!(
            "{}:{}: `{cmd}` in {:.1} s",
            c.file,
            c.line,
            t0.elapsed().as_secs_f64()
        );
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        if let Some(s) = self.served.as_mut() {
            let _ = s.child.kill();
            let _ = s.child.wait();
        }
    }
}

/// The layout docs/worlds.md shows (its ```json block).
fn worlds_layout() -> String {
    let text = std::fs::read_to_string(Path::new(ROOT).join(WORLDS)).unwrap();
    let start = text
        .find("```json\n")
        .expect("docs/worlds.md shows a layout")
        + 8;
    let len = text[start..].find("```").unwrap();
    text[start..start + len].to_string()
}

fn tools_present() {
    for tool in ["bash", "jq", "openssl", "curl", "python3"] {
        let found = Command::new("sh")
            .args(["-c", &format!("command -v {tool}")])
            .output()
            .unwrap();
        assert!(
            found.status.success(),
            "{tool} is not installed: the docs' commands use it (apt-get install {tool}; \
             .ci/run installs it)"
        );
    }
}

/// Runs one doc file's runnable commands in doc order.
fn run_doc(file: &'static str) {
    tools_present();
    let t0 = Instant::now();
    let found = documented();
    let mut session = Session::new(file);
    let mut ran = 0;
    for c in found.commands.iter().filter(|c| c.file == file) {
        let planned = plan_of(c).unwrap_or_else(|| {
            panic!(
                "{}:{}: `{}` is not planned (see every_documented_command_is_planned_and_every_plan_is_documented)",
                c.file, c.line, c.text
            )
        });
        match planned.plan {
            AsWritten => session.run(c, &c.text, 0, planned.expect),
            Short(form) => session.run(c, form, 0, planned.expect),
            Refused(status) => session.run(c, &c.text, status, planned.expect),
            Serve => session.serve(c, &c.text, planned.expect),
            Covered(_) | NotRunnable(_) => continue,
        }
        ran += 1;
    }
    session.stop();
    assert!(ran > 0, "{file}: nothing ran");
    eprintln!(
        "{file}: {ran} commands in {:.1} s",
        t0.elapsed().as_secs_f64()
    );
}

#[test]
fn readme_commands_run() {
    run_doc(README);
}

#[test]
fn benchmarks_commands_run() {
    run_doc(BENCH);
}

#[test]
fn firl_commands_run() {
    run_doc(FIRL);
}

#[test]
fn operations_commands_run() {
    run_doc(OPS);
}

#[test]
fn operator_cli_session_runs() {
    run_doc(CLI);
}

#[test]
fn proofs_commands_run() {
    run_doc(PROOFS);
}

#[test]
fn render_and_teach_commands_run() {
    run_doc(RENDER);
}

#[test]
fn service_session_runs() {
    run_doc(SERVICE);
}

#[test]
fn sessions_commands_run() {
    run_doc(SESSIONS);
}

#[test]
fn skill_pools_commands_run() {
    run_doc(POOLS);
}

#[test]
fn worlds_commands_run() {
    run_doc(WORLDS);
}
