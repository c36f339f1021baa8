//! The `cutpose` binary: parse the command line, set up logging, dispatch.

use std::process::ExitCode;

use clap::Parser;
use cutpose::cli::{Cli, Command, ModelsCommand};
use cutpose::{models_cmd, serve};
use cutpose_engine::EngineOptions;

/// jemalloc for the whole process: the binary's own allocations and, because the override
/// feature exports `malloc`/`free` from the executable, ONNX Runtime's too. glibc's malloc
/// kept what per-request threads freed in its arenas (the dynamic mmap threshold turns
/// large buffers into heap that is never returned), so `serve` grew from ~210 to ~290 MB in
/// its first requests and stayed there; jemalloc returns dirty pages to the system after a
/// decay period on background threads. Measured in docs/reliability.md ("Memory").
#[global_allocator]
static GLOBAL: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

fn main() -> ExitCode {
    let cli = Cli::parse();
    let filter = tracing_subscriber::EnvFilter::try_new(&cli.log)
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let ansi = cutpose::cli::log_colour(
        std::io::IsTerminal::is_terminal(&std::io::stderr()),
        std::env::var_os("NO_COLOR").as_deref(),
    );
    tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr).with_ansi(ansi).init();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let plain = EngineOptions { ort_lib: cli.ort_lib.clone(), ..EngineOptions::default() };
    match cli.command {
        Command::Serve(args) => {
            // Blocking threads only run admitted requests (and the loader), so a few more
            // than the in-flight limit suffice; fewer threads, fewer malloc arenas.
            let runtime = tokio::runtime::Builder::new_multi_thread()
                .enable_all()
                .max_blocking_threads(args.max_in_flight.max(1) + 2)
                .build()?;
            let stopped = runtime.block_on(serve::run(args, cli.ort_lib))?;
            // Work that outlived the drain (a frame still decoding) is not waited for.
            runtime.shutdown_timeout(std::time::Duration::from_millis(500));
            Ok(match stopped {
                serve::Stopped::Drained => ExitCode::SUCCESS,
                serve::Stopped::Forced => ExitCode::from(130),
            })
        }
        Command::Score(cmd) => cutpose::score::dispatch(cmd, cli.ort_lib),
        Command::TrainSvm(args) => cutpose::train_svm::run(&args),
        Command::Phenotype(cmd) => cutpose::phenotype::dispatch(cmd, cli.ort_lib),
        Command::Models { command: ModelsCommand::List { repo, json } } => {
            models_cmd::list(&repo, &plain, json)
        }
        Command::Models { command: ModelsCommand::Check { repo } } => models_cmd::check(&repo, &plain),
    }
}
