//! `motorlab`: the command line. Parses arguments, calls the library crates, prints.
//! Errors end as one line on stderr and exit status 1 — never a panic or a backtrace.

#![forbid(unsafe_code)]

mod model;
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
    /// Validate a configuration file and explain what it sets up.
    CheckConfig {
        /// Configuration file (TOML).
        file: PathBuf,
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
        Command::CheckConfig { file } => model::check_config(&file),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("motorlab: error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
