//! `motorlab`: the command line. Parses arguments, calls the library crates, prints.
//! Errors end as one line on stderr and exit status 1 — never a panic or a backtrace.

#![forbid(unsafe_code)]

mod bench;
mod daemon;
mod evaluate;
mod model;
mod setup;
mod simulate;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Model-based fault detection on a DC motor bench (Alkaya & Eker's Luenberger
/// observer), on an NI PCI-6229 or a loopback simulated card.
#[derive(Debug, Parser)]
#[command(name = "motorlab", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the design: A, B, C; Ad, Bd; L; plant and observer poles; sensor-bias gain g.
    Model {
        /// Configuration file (TOML).
        #[arg(long, short)]
        config: PathBuf,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
    /// Run one experiment offline on the simulated card, as fast as the CPU allows.
    Simulate {
        /// Configuration file (TOML).
        #[arg(long, short)]
        config: PathBuf,
        /// One of the paper's runs: fault-free, abrupt, incipient, intermittent, sensor-failure.
        #[arg(
            long,
            conflicts_with = "schedule",
            required_unless_present = "schedule"
        )]
        scenario: Option<String>,
        /// A schedule file (JSON) instead of a scenario.
        #[arg(long)]
        schedule: Option<PathBuf>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Write every tick to this CSV file: t_s,u_v,y,y_hat,r,alarm.
        #[arg(long)]
        csv: Option<PathBuf>,
    },
    /// Evaluate every detector of a configuration on its simulated card: false
    /// alarms per hour on fault-free noise, then a grid of faults (each kind, on the
    /// sensor and the actuator, at several sizes) with detection delays and the
    /// diagnosis of each alarm against the truth. Seeded Monte Carlo on every core.
    Evaluate {
        /// Configuration file (TOML).
        #[arg(long, short)]
        config: PathBuf,
        /// Seeds per scenario of the grid.
        #[arg(long, default_value_t = 20)]
        runs: usize,
        /// The first noise seed (runs use seed, seed + 1, …).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Hours of fault-free monitoring simulated for the false-alarm rates.
        #[arg(long, default_value_t = 10.0)]
        hours: f64,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
        /// Write SVG figures into this directory: delay against fault size, the
        /// trade-off of delay against false alarms, the confusion matrices.
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// Validate a configuration file and explain what it sets up.
    CheckConfig {
        /// Configuration file (TOML).
        file: PathBuf,
    },
    /// Run the daemon: the real-time loop on the configured card, the REST API and the
    /// WebSocket stream on `[server] listen`, experiments recorded under `[storage] dir`.
    Run {
        /// Configuration file (TOML).
        #[arg(long, short)]
        config: PathBuf,
        /// Listen here instead of `[server] listen` (e.g. 127.0.0.1:0 for any port).
        #[arg(long)]
        listen: Option<std::net::SocketAddr>,
        /// Record here instead of `[storage] dir`.
        #[arg(long)]
        storage: Option<PathBuf>,
        /// Serve the dashboard from this directory (development: `web/dist` after
        /// `npm run build` in `web/`).
        #[arg(long)]
        web_dir: Option<PathBuf>,
    },
    /// Serve the lab view: one page with a tile per bench, their alarms and the lab's
    /// alarm history, fed by the lab's NATS server (every browser connects to its
    /// WebSocket listener; no bench daemon serves the viewers).
    Lab {
        /// The NATS server's WebSocket listener, which the browsers connect to:
        /// ws://HOST:PORT (its `websocket { port }`), or wss://.
        #[arg(long)]
        nats: String,
        /// Listen here.
        #[arg(long, default_value = "127.0.0.1:8070")]
        listen: std::net::SocketAddr,
        /// The benches' `[nats] subject_prefix`.
        #[arg(long, default_value = motorlab_config::nats::DEFAULT_SUBJECT_PREFIX)]
        prefix: String,
        /// A viewer's NATS user (every browser gets it: a user that may only
        /// subscribe).
        #[arg(long)]
        user: Option<String>,
        /// Its password (or env MOTORLAB_LAB_PASSWORD).
        #[arg(long, env = "MOTORLAB_LAB_PASSWORD", hide_env_values = true)]
        password: Option<String>,
        /// A viewer's token instead (or env MOTORLAB_LAB_TOKEN).
        #[arg(long, env = "MOTORLAB_LAB_TOKEN", hide_env_values = true)]
        token: Option<String>,
    },
    /// Write 0 V to the configured card's outputs and exit (a service's stop hook:
    /// Comedi keeps the last output value after a crash).
    SafeState {
        /// Configuration file (TOML).
        #[arg(long, short)]
        config: PathBuf,
    },
    /// Run the real-time loop on the configured card and report its timing: wake-up
    /// latency (p50, p99, p99.9, max), compute time, overruns. 0 V on the motor unless
    /// --voltage says otherwise.
    LoopBench {
        /// Configuration file (TOML).
        #[arg(long, short)]
        config: PathBuf,
        /// How long to run (s).
        #[arg(long)]
        seconds: f64,
        /// Loop period (s) instead of the configuration's; the observer is redesigned
        /// for it.
        #[arg(long)]
        period_s: Option<f64>,
        /// Voltage on the motor during the run (V).
        #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
        voltage: f64,
        /// Consecutive missed periods that stop the run, instead of the
        /// configuration's `deadman_misses` (to measure an overrun rate at a period the
        /// machine cannot hold).
        #[arg(long)]
        deadman_misses: Option<u64>,
        /// Print one JSON object instead of text.
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Model { config, json } => model::run(&config, json),
        Command::Simulate {
            config,
            scenario,
            schedule,
            json,
            csv,
        } => simulate::run(&simulate::Args {
            config,
            scenario,
            schedule,
            json,
            csv,
        }),
        Command::Evaluate {
            config,
            runs,
            seed,
            hours,
            json,
            plot,
        } => evaluate::run(&evaluate::Args {
            config,
            runs,
            seed,
            hours,
            json,
            plot,
        }),
        Command::CheckConfig { file } => model::check_config(&file),
        Command::Run {
            config,
            listen,
            storage,
            web_dir,
        } => daemon::run(&config, listen, storage, web_dir),
        Command::Lab {
            nats,
            listen,
            prefix,
            user,
            password,
            token,
        } => daemon::lab(
            motorlab_server::http::lab::LabConfig {
                nats_ws: nats,
                prefix,
                user,
                password,
                token,
            },
            listen,
        ),
        Command::SafeState { config } => bench::safe_state(&config),
        Command::LoopBench {
            config,
            seconds,
            period_s,
            voltage,
            deadman_misses,
            json,
        } => bench::loop_bench(&bench::Args {
            config: &config,
            seconds,
            period_s,
            voltage_v: voltage,
            deadman_misses,
            json,
        }),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("motorlab: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
