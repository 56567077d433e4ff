//! The `formationd` command line: parses arguments, sets up tracing and calls the library.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use formationd::config::Config;
use formationd::field::Dispersion;
use formationd::simulate::SimOptions;

/// MAVLink offboard guidance daemon that flies multirotors in formation.
#[derive(Parser, Debug)]
#[command(name = "formationd", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// The bundled SITL fleet and the daemon in one process over loopback UDP.
    Demo {
        /// Number of vehicles.
        #[arg(long, default_value_t = 8)]
        vehicles: usize,
        /// Which autopilot the simulated vehicles imitate.
        #[arg(long, value_enum, default_value_t = formationd_sitl::Personality::Px4)]
        personality: formationd_sitl::Personality,
        /// Give up after this many seconds.
        #[arg(long, default_value_t = 90.0)]
        seconds: f64,
        /// Write the log, the figures and an HTML report into this directory.
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Fly the formation of a configuration (until SIGINT/SIGTERM).
    Run {
        /// The configuration file (TOML) with [daemon] and [[vehicle]] blocks.
        config: PathBuf,
        /// Connect, read, compute and log setpoints; send none and change no mode.
        #[arg(long)]
        dry_run: bool,
    },
    /// Validate a configuration and print the values derived from it.
    Check {
        /// The configuration file (TOML).
        config: PathBuf,
        /// Also connect to every configured vehicle and print what it reports.
        #[arg(long)]
        live: bool,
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
        /// Write the log, the figures and an HTML report into this directory.
        #[arg(long)]
        report: Option<PathBuf>,
    },
    /// Run the bundled SITL fleet: N simulated PX4/ArduPilot multirotors over UDP.
    Sitl(formationd_sitl::cli::SitlArgs),
    /// Draw SVG figures (formation views, weighted distance, pair distances, speed) from a CSV log.
    Plot {
        /// The per-agent per-step CSV log (from simulate, demo or run).
        log: PathBuf,
        /// Directory to write formation.svg, distance.svg, pairs.svg and speed.svg into.
        #[arg(long)]
        out: PathBuf,
    },
    /// Send an operator command to a running daemon.
    Ctl {
        /// The daemon's control socket ([daemon] control_socket).
        socket: PathBuf,
        /// status, hold, land or resume.
        #[arg(value_parser = ["status", "hold", "land", "resume"])]
        command: String,
        /// A vehicle name or system id (default: all).
        vehicle: Option<String>,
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

fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .context("starting the async runtime")
}

/// Resolves on SIGINT or SIGTERM.
async fn termination() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        if let Ok(mut term) = signal(SignalKind::terminate()) {
            tokio::select! {
                _ = tokio::signal::ctrl_c() => {}
                _ = term.recv() => {}
            }
            return;
        }
    }
    let _ = tokio::signal::ctrl_c().await;
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Check { config, live } => {
            let config = Config::load(&config)?;
            print!("{}", formationd::check::describe(&config));
            if live {
                let out = runtime()?.block_on(formationd::live::probe(&config))?;
                print!("{out}");
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Simulate {
            config,
            out,
            dispersion,
            report,
        } => {
            let config = Config::load(&config)?;
            let opts = SimOptions {
                dispersion: dispersion.map(|d| match d.as_str() {
                    "thesis" => Dispersion::Thesis,
                    _ => Dispersion::Surface,
                }),
            };
            let summary = formationd::simulate::run_to_files(&config, &opts, out, report)?;
            print!("{}", summary.render());
            Ok(ExitCode::SUCCESS)
        }
        Command::Plot { log, out } => {
            for path in formationd::plot::plot_log(&log, &out)? {
                println!("{}", path.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Sitl(args) => formationd_sitl::cli::main(args)
            .map(|_| ExitCode::SUCCESS)
            .map_err(Into::into),
        Command::Run { config, dry_run } => {
            let config = Config::load(&config)?;
            let report = runtime()?.block_on(formationd::link::run(
                &config,
                formationd::link::RunOptions { dry_run },
                termination(),
                formationd::link::NoWatch,
            ))?;
            println!(
                "ran {:.1} s, {} ticks ({} late), formed {}",
                report.seconds,
                report.ticks,
                report.late_ticks,
                report
                    .formed_at
                    .map(|t| format!("at {t:.1} s"))
                    .unwrap_or_else(|| "never".into())
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Demo {
            vehicles,
            personality,
            seconds,
            report,
        } => {
            let opts = formationd::demo::DemoOptions {
                vehicles,
                personality,
                seconds,
                report,
            };
            let outcome = runtime()?.block_on(formationd::demo::run(opts, termination()))?;
            print!("{}", outcome.render());
            Ok(if outcome.success() {
                ExitCode::SUCCESS
            } else {
                ExitCode::from(1)
            })
        }
        Command::Ctl {
            socket,
            command,
            vehicle,
        } => {
            let line = match vehicle {
                Some(v) => format!("{command} {v}"),
                None => command,
            };
            let answer = runtime()?
                .block_on(formationd::link::ctl(&socket, &line))
                .with_context(|| format!("talking to {}", socket.display()))?;
            print!("{answer}");
            Ok(if answer.starts_with("error") {
                ExitCode::from(1)
            } else {
                ExitCode::SUCCESS
            })
        }
    }
}
