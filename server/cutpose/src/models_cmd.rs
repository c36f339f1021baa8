//! `cutpose models list` and `cutpose models check`.

use std::path::Path;
use std::process::ExitCode;

use cutpose_engine::{EngineOptions, Repository};

/// Prints every model of the repository (a table, or JSON).
pub fn list(repo: &Path, opts: &EngineOptions, json: bool) -> anyhow::Result<ExitCode> {
    let repository = Repository::open(repo, opts)?;
    if json {
        let listing = serde_json::json!({
            "ort": repository.ort(),
            "pipelines": repository.pipelines(),
            "models": repository.models(),
        });
        println!("{}", serde_json::to_string_pretty(&listing)?);
        return Ok(ExitCode::SUCCESS);
    }
    let ort = repository.ort();
    println!("ONNX Runtime {} ({})", ort.version, ort.path.display());
    for m in repository.models() {
        println!("{}  role={:?}  format={}  provider={}", m.name, m.role, m.format, m.provider);
        for i in &m.inputs {
            println!("    in   {i}");
        }
        for o in &m.outputs {
            println!("    out  {o}");
        }
        if !m.classes.is_empty() {
            println!("    classes {:?}", m.classes);
        }
        if !m.keypoints.is_empty() {
            println!("    keypoints {:?}", m.keypoints);
        }
    }
    for (name, p) in repository.pipelines() {
        let slots: Vec<String> =
            p.slots().iter().map(|(slot, model)| format!("{}={model}", slot.key())).collect();
        println!("pipeline {name}: {}", slots.join(" "));
    }
    Ok(ExitCode::SUCCESS)
}

/// Checks every model against its declared contract: one line per model; exit 1 on any failure.
pub fn check(repo: &Path, opts: &EngineOptions) -> anyhow::Result<ExitCode> {
    let report = Repository::check(repo, opts)?;
    for m in &report.models {
        match &m.result {
            Ok(info) => println!("OK    {}  ({}, {:?})", m.name, info.format, info.role),
            Err(reason) => println!("FAIL  {}: {reason}", m.name),
        }
    }
    for (name, result) in &report.pipelines {
        match result {
            Ok(()) => println!("OK    pipeline {name}"),
            Err(reason) => println!("FAIL  pipeline {name}: {reason}"),
        }
    }
    Ok(if report.all_ok() { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}
