//! Grape pipeline P2 through the real binary: the demo repository's planted detector sees a
//! cluster at image box (240, 200)–(400, 400) on a 640×480 frame, and its planted
//! segmenter classifies pixels by colour, so a painted scene segments as painted.

mod common;

use common::{Server, png, post_frame, root};
use image::{DynamicImage, ImageBuffer, Luma, Rgb, RgbImage};

const GRAPE: [u8; 3] = [128, 0, 128];
const STEM: [u8; 3] = [0, 255, 0];
const BRANCH: [u8; 3] = [160, 82, 45];
const F: f64 = 600.0;
const C: (f64, f64) = (320.0, 240.0);
const CAMERA: &[u8] = br#"{"fx": 600, "fy": 600, "cx": 320, "cy": 240, "depth_scale": 0.001}"#;

struct Scene {
    rgb: RgbImage,
    depth: ImageBuffer<Luma<u16>, Vec<u16>>,
}

impl Scene {
    fn new() -> Self {
        Self { rgb: RgbImage::new(640, 480), depth: ImageBuffer::from_pixel(640, 480, Luma([1500])) }
    }

    fn paint(&mut self, [u0, v0, u1, v1]: [u32; 4], colour: [u8; 3], z_mm: u16) -> &mut Self {
        for v in v0..v1 {
            for u in u0..u1 {
                self.rgb.put_pixel(u, v, Rgb(colour));
                self.depth.put_pixel(u, v, Luma([z_mm]));
            }
        }
        self
    }

    fn post(&self, server: &Server) -> serde_json::Value {
        let rgb = png(DynamicImage::ImageRgb8(self.rgb.clone()));
        let depth = png(DynamicImage::ImageLuma16(self.depth.clone()));
        let options = br#"{"pipeline": "grape"}"#;
        let (status, json) =
            post_frame(server, &[("rgb", &rgb), ("depth", &depth), ("camera", CAMERA), ("options", options)]);
        assert_eq!(status, 200, "{json}");
        json
    }
}

fn deproject(u: f64, v: f64, z: f64) -> [f64; 3] {
    [(u - C.0) * z / F, (v - C.1) * z / F, z]
}

fn position(json: &serde_json::Value) -> ([f64; 3], String) {
    let t = &json["targets"][0];
    let pose = &t["cut_pose"];
    let p = [0, 1, 2].map(|i| pose["position"][i].as_f64().unwrap_or(f64::NAN));
    (p, pose["method"].as_str().unwrap_or_default().to_string())
}

fn dist_mm(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt() * 1e3
}

#[test]
fn each_method_is_chosen_and_lands_where_expected() {
    let server = Server::start(&root().join("models"), &[]);

    // Stem above the cluster: segmented, at the stem pixels' mean (u 315..325, v 150..200) in
    // X and Y; in Z on the fitted stem axis, between the painted (flat) surface and the axis of
    // a round stem as wide (10 px at 0.52 m: radius 4.3 mm).
    let mut s = Scene::new();
    s.paint([240, 200, 400, 400], GRAPE, 500).paint([230, 120, 410, 140], BRANCH, 540).paint(
        [315, 150, 325, 200],
        STEM,
        520,
    );
    let json = s.post(&server);
    let (p, method) = position(&json);
    assert_eq!(method, "segmented", "{json}");
    let want = deproject(319.5, 174.5, 0.520);
    let radius_mm = 0.5 * 10.0 * 0.520 / F * 1e3;
    let dz_mm = (p[2] - want[2]) * 1e3;
    assert!(dist_mm([p[0], p[1], want[2]], want) < 3.0, "segmented {p:?} vs {want:?}: {json}");
    assert!((-1.0..=radius_mm + 1.0).contains(&dz_mm), "segmented {p:?} vs {want:?}: {json}");
    assert_eq!(json["targets"][0]["class"], "grape");

    // No stem, a branch above: the grape & branch fallback, between the cluster top and the branch.
    let mut s = Scene::new();
    s.paint([240, 200, 400, 400], GRAPE, 500).paint([230, 120, 410, 140], BRANCH, 540);
    let json = s.post(&server);
    let (p, method) = position(&json);
    assert_eq!(method, "grape-branch", "{json}");
    let top = deproject(320.0, 200.0, 0.500);
    let branch = deproject(320.0, 139.0, 0.540);
    let mid = [0, 1, 2].map(|i| (top[i] + branch[i]) / 2.0);
    assert!(dist_mm(p, mid) < 10.0, "grape-branch {p:?} vs {mid:?}: {json}");

    // The cluster alone: grape-only, 15 mm above its top and 45 mm behind its depth.
    let mut s = Scene::new();
    s.paint([240, 200, 400, 400], GRAPE, 500);
    let json = s.post(&server);
    let (p, method) = position(&json);
    assert_eq!(method, "grape-only", "{json}");
    let top = deproject(320.0, 200.0, 0.500);
    let want = [top[0], top[1] - 0.015, 0.545];
    assert!(dist_mm(p, want) < 5.0, "grape-only {p:?} vs {want:?}: {json}");
}
