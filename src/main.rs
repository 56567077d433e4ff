//! The `formationd` command line: parses arguments, sets up tracing and calls the library.

use std::path::PathBuf;
use std::process::ExitCode;

use std::io::Write as _;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use formationd::config::Config;
use formationd::field::Dispersion;
use formationd::simulate::{self, SimOptions};

/// MAVLink offboard guidance daemon that flies multirotors in formation.
#[derive(Parser, Debug)]
#[command(name = "formationd", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Validate a configuration and print the values derived from it.
    Check {
        /// The configuration file (TOML).
        config: PathBuf,
    },
    /// Run a deterministic offline simulation of a configuration.
    Simulate {
        /// The configuration file (TOML) with a [simulate] block.
        config: PathBuf,
        /// Write the per-agent per-step log here (CSV).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override the configured dispersion mode.
        #[arg(long, value_parser = ["thesis", "surface"])]
        dispersion: Option<String>,
    },
    /// Draw SVG figures (formation views, weighted distance, pair distances, speed) from a CSV log.
    Plot {
        /// The per-agent per-step CSV log (from simulate, demo or run).
        log: PathBuf,
        /// Directory to write formation.svg, distance.svg, pairs.svg and speed.svg into.
        #[arg(long)]
        out: PathBuf,
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("formationd: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Check { config } => {
            let config = Config::load(&config)?;
            print!("{}", formationd::check::describe(&config));
            Ok(ExitCode::SUCCESS)
        }
        Command::Simulate {
            config,
            out,
            dispersion,
        } => {
            let config = Config::load(&config)?;
            let opts = SimOptions {
                dispersion: dispersion.map(|d| match d.as_str() {
                    "thesis" => Dispersion::Thesis,
                    _ => Dispersion::Surface,
                }),
            };
            let summary = match out {
                Some(path) => {
                    let file = std::fs::File::create(&path)
                        .with_context(|| format!("creating {}", path.display()))?;
                    let mut w = std::io::BufWriter::new(file);
                    let s = simulate::run(&config, &opts, Some(&mut w), |_, _| {})?;
                    w.flush()
                        .with_context(|| format!("writing {}", path.display()))?;
                    s
                }
                None => simulate::run(&config, &opts, None, |_, _| {})?,
            };
            print!("{}", summary.render());
            Ok(ExitCode::SUCCESS)
        }
        Command::Plot { log, out } => {
            for path in formationd::plot::plot_log(&log, &out)? {
                println!("{}", path.display());
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}
