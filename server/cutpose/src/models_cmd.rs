//! `cutpose models list` and `cutpose models check`.

use std::collections::HashMap;
use std::path::Path;
use std::process::ExitCode;

use cutpose_core::formats::ModelSpec;
use cutpose_core::pipeline::{ModelChoice, PipelineKind, resolve_models};
use cutpose_engine::{EngineOptions, ModelCheck, PipelineEntry, Repository};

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
        println!(
            "{}  role={:?}  format={}  provider={} (requested {})",
            m.name, m.role, m.format, m.provider, m.provider_requested
        );
        if let Some(note) = &m.provider_note {
            println!("    provider note: {note}");
        }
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
        let slots: Vec<String> = p.slots().iter().map(|(key, model)| format!("{key}={model}")).collect();
        println!("pipeline {name}: {}", slots.join(" "));
    }
    Ok(ExitCode::SUCCESS)
}

/// Checks every model against its declared contract and every pipeline against what it
/// needs (the resolver requests use): one line each; exit 1 on any failure.
pub fn check(repo: &Path, opts: &EngineOptions) -> anyhow::Result<ExitCode> {
    let report = Repository::check(repo, opts)?;
    let mut ok = true;
    if report.models.is_empty() {
        println!("FAIL  {}: lists no models", repo.join(cutpose_engine::repository::MANIFEST_FILE).display());
        ok = false;
    }
    for m in &report.models {
        match &m.result {
            Ok(info) => println!("OK    {}  ({}, {:?})", m.name, info.format, info.role),
            Err(reason) => {
                println!("FAIL  {}: {reason}", m.name);
                ok = false;
            }
        }
    }
    let specs: HashMap<String, ModelSpec> =
        report.models.iter().filter_map(|m| m.spec.clone()).map(|s| (s.name.clone(), s)).collect();
    for (name, table) in &report.pipelines {
        match table
            .as_ref()
            .map_err(String::clone)
            .and_then(|t| check_pipeline(name, t, &report.models, &specs))
        {
            Ok(()) => println!("OK    pipeline {name}"),
            Err(reason) => {
                println!("FAIL  pipeline {name}: {reason}");
                ok = false;
            }
        }
    }
    Ok(if ok { ExitCode::SUCCESS } else { ExitCode::FAILURE })
}

/// A pipeline passes when every model it names loaded and the resolver accepts them.
fn check_pipeline(
    name: &str,
    table: &PipelineEntry,
    models: &[ModelCheck],
    specs: &HashMap<String, ModelSpec>,
) -> Result<(), String> {
    for (key, model) in table.slots() {
        if let Some(m) = models.iter().find(|m| m.name == model)
            && m.result.is_err()
        {
            return Err(format!("its {key} '{model}' failed to load"));
        }
    }
    let kind: PipelineKind = name.parse()?;
    let defaults = table.choice();
    resolve_models(kind, specs, Some(&defaults), &ModelChoice::default())
        .map(|_| ())
        .map_err(|e| e.to_string())
}
