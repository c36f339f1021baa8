//! Writes the example row of pipeline P5 (`examples/row/`, `examples/row-post/`) from the
//! synthetic row generator of the tests, with the exact answers in `truth.json`.
//!
//! `cargo run -p cutpose-core --example gen_row -- [OUT_DIR]` (default `examples`, from the
//! repository root). Deterministic: the same bytes every time.

#[path = "../tests/common/row.rs"]
mod row;

use std::path::{Path, PathBuf};

use image::{ImageBuffer, Luma};
use row::{RowRun, RowSpec, RowWorld};

fn write_run(dir: &Path, spec: &RowSpec, run: &RowRun) -> std::io::Result<()> {
    std::fs::create_dir_all(dir)?;
    for img in &run.images {
        let stem = img.stem();
        img.rgb.save(dir.join(format!("{stem}.png"))).map_err(std::io::Error::other)?;
        let depth: ImageBuffer<Luma<u16>, Vec<u16>> =
            ImageBuffer::from_raw(spec.width, spec.height, img.depth_mm.clone())
                .ok_or_else(|| std::io::Error::other("depth size"))?;
        depth.save(dir.join(format!("{stem}_depth.png"))).map_err(std::io::Error::other)?;
    }
    let c = run.camera;
    let camera =
        serde_json::json!({"fx": c.fx, "fy": c.fy, "cx": c.cx, "cy": c.cy, "depth_scale": c.depth_scale});
    std::fs::write(dir.join("camera.json"), serde_json::to_string_pretty(&camera)? + "\n")
}

fn truth(spec: &RowSpec, world: &RowWorld, pre: &RowRun, post: &RowRun) -> serde_json::Value {
    let s = spec.px_per_mm();
    let plots: Vec<serde_json::Value> = (0..3)
        .map(|p| {
            let radii: Vec<f64> =
                world.fruit.iter().filter(|f| world.trusses[f.truss].plot == p).map(|f| f.r_mm).collect();
            let harvested: Vec<f64> = world
                .fruit
                .iter()
                .filter(|f| world.trusses[f.truss].plot == p && world.trusses[f.truss].harvested)
                .map(|f| f.r_mm)
                .collect();
            serde_json::json!({
                "plot": p,
                "fruit": radii.len(),
                "trusses": world.trusses.iter().filter(|t| t.plot == p).count(),
                "harvested_trusses": world.trusses.iter().filter(|t| t.plot == p && t.harvested).count(),
                "harvested_fruit": harvested.len(),
                "mean_radius_mm": radii.iter().sum::<f64>() / radii.len() as f64,
                "harvested_mean_radius_mm": harvested.iter().sum::<f64>() / harvested.len().max(1) as f64,
            })
        })
        .collect();
    let trusses: Vec<serde_json::Value> = world
        .trusses
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let members: Vec<_> = world.fruit.iter().filter(|f| f.truss == i).collect();
            let (x, y) = members.iter().fold((0.0, 0.0), |a, f| {
                let p = spec.to_row_px(pre.stop_mm[0], f.x_mm, f.y_mm);
                (a.0 + p.0, a.1 + p.1)
            });
            let n = members.len() as f64;
            serde_json::json!({"plot": t.plot, "harvested": t.harvested, "fruit": members.len(), "x_px": x / n, "y_px": y / n})
        })
        .collect();
    serde_json::json!({
        "generator": "cargo run -p cutpose-core --example gen_row (server/cutpose-core/tests/common/row.rs)",
        "row_frame": "x right, y up, pixels; origin the lower-left corner of the first image (camera 0, first stop)",
        "px_per_mm": s,
        "fruit": world.fruit.len(),
        "ribbons": world.ribbons.len(),
        "back_row_fruit": world.back_row.len(),
        "camera_offsets_px": (0..3).map(|k| { let (dx, dy) = spec.camera_offset_px(k); [dx, dy] }).collect::<Vec<_>>(),
        "column_offsets_px": pre.stop_mm.iter().map(|x| [(x - pre.stop_mm[0]) * s, 0.0]).collect::<Vec<_>>(),
        "post_column_offsets_px": post.stop_mm.iter().map(|x| [(x - post.stop_mm[0]) * s, 0.0]).collect::<Vec<_>>(),
        "plots": plots,
        "trusses": trusses,
    })
}

fn main() -> std::io::Result<()> {
    let out = std::env::args().nth(1).map_or_else(|| PathBuf::from("examples"), PathBuf::from);
    let spec = RowSpec::default();
    let world = spec.world();
    let pre = spec.render(&world, false, 5);
    let post_spec = RowSpec { start_mm: 30.0, ..spec.clone() };
    let post = post_spec.render(&world, true, 9);
    write_run(&out.join("row"), &spec, &pre)?;
    write_run(&out.join("row-post"), &post_spec, &post)?;
    // Plot mean fruit weight, g: a sphere of density 1 g/cm³ at the plot's mean radius.
    let mut weights = String::from("plot,weight\n");
    for p in 0..3 {
        let r_cm = spec.plot_radius_mm[p] / 10.0;
        weights += &format!("{p},{:.1}\n", 4.0 / 3.0 * std::f64::consts::PI * r_cm.powi(3));
    }
    std::fs::write(out.join("row").join("plot_weights.csv"), weights)?;
    let t = truth(&spec, &world, &pre, &post);
    std::fs::write(out.join("row").join("truth.json"), serde_json::to_string_pretty(&t)? + "\n")?;
    println!(
        "wrote {} and {} ({} images each)",
        out.join("row").display(),
        out.join("row-post").display(),
        pre.images.len()
    );
    Ok(())
}
