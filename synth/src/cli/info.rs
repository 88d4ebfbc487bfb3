//! `synth info`: what a scene loads as (layout, frame counts per split, intrinsics, pose source,
//! bounds, depth); `--json` adds every frame's name and camera-to-world pose.

use std::io::Write;

use anyhow::Result;
use serde::Serialize;

use crate::dataset::{Bounds, Dataset, DatasetArgs, Frame, Intrinsics, Layout, PoseSource, SkippedFrame, Split};

#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    #[command(flatten)]
    pub dataset: DatasetArgs,
    /// Print JSON (the summary plus every frame's name, camera-to-world pose and intrinsics).
    #[arg(long)]
    pub json: bool,
}

/// The JSON `synth info --json` prints.
#[derive(Clone, Debug, Serialize)]
pub struct Info {
    pub name: String,
    pub root: String,
    pub layout: Layout,
    pub layout_description: String,
    pub pose_source: PoseSource,
    pub pose_source_description: String,
    pub convention: &'static str,
    pub train: SplitInfo,
    pub test: SplitInfo,
    pub depth: bool,
    pub camera_bounds: Option<Bounds>,
    pub scene_bounds: Option<Bounds>,
    pub points: usize,
    pub skipped: Vec<SkippedFrame>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<Vec<FrameInfo>>,
}

#[derive(Clone, Debug, Serialize)]
pub struct SplitInfo {
    pub frames: usize,
    pub stride: usize,
    pub sequences: Vec<String>,
    /// Distinct RGB intrinsics (one entry when every frame shares them).
    pub intrinsics: Vec<Intrinsics>,
    pub depth_intrinsics: Vec<Intrinsics>,
}

#[derive(Clone, Debug, Serialize)]
pub struct FrameInfo {
    pub name: String,
    pub split: Split,
    #[serde(flatten)]
    pub pinhole: splat::camera::CameraJson,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub depth: Option<String>,
}

impl Info {
    pub fn of(d: &Dataset, with_frames: bool) -> Info {
        Info {
            name: d.name.clone(),
            root: d.root.display().to_string(),
            layout: d.layout,
            layout_description: d.layout.as_str().into(),
            pose_source: d.pose_source,
            pose_source_description: d.pose_source.as_str().into(),
            convention: "opencv_c2w",
            train: SplitInfo::of(d, Split::Train),
            test: SplitInfo::of(d, Split::Test),
            depth: d.has_depth(),
            camera_bounds: Bounds::of_points(d.all_frames().map(|f| f.camera.centre())),
            scene_bounds: d.scene_bounds,
            points: d.points.len(),
            skipped: d.skipped.clone(),
            frames: with_frames.then(|| d.all_frames().map(FrameInfo::of).collect()),
        }
    }
}

impl SplitInfo {
    fn of(d: &Dataset, s: Split) -> SplitInfo {
        SplitInfo {
            frames: d.frames(s).len(),
            stride: if s == Split::Train { d.train_stride } else { d.test_stride },
            sequences: d.sequences(s),
            intrinsics: d.distinct_intrinsics(s),
            depth_intrinsics: d.distinct_depth_intrinsics(s),
        }
    }
}

impl FrameInfo {
    fn of(f: &Frame) -> FrameInfo {
        FrameInfo {
            name: f.name.clone(),
            split: f.split,
            pinhole: (&f.camera).into(),
            depth: f.depth.as_ref().map(|r| r.path.display().to_string()),
        }
    }
}

pub fn run(args: &Args) -> Result<()> {
    let dataset = args.dataset.open()?;
    let info = Info::of(&dataset, args.json);
    let mut out = std::io::stdout().lock();
    if args.json {
        serde_json::to_writer_pretty(&mut out, &info)?;
        writeln!(out)?;
    } else {
        write!(out, "{}", text(&info))?;
    }
    Ok(())
}

fn intrinsics_text(k: &[Intrinsics]) -> String {
    match k {
        [] => "none".into(),
        [k] => format!("{}x{} fx {:.3} fy {:.3} cx {:.3} cy {:.3}", k.width, k.height, k.fx, k.fy, k.cx, k.cy),
        many => {
            let (lo, hi) = many.iter().fold((f64::MAX, f64::MIN), |(a, b), k| (a.min(k.fx), b.max(k.fx)));
            let sizes: Vec<String> =
                many.iter().map(|k| format!("{}x{}", k.width, k.height)).fold(Vec::new(), |mut v, s| {
                    if !v.contains(&s) {
                        v.push(s);
                    }
                    v
                });
            format!("{} distinct: {} fx {lo:.3}..{hi:.3}", many.len(), sizes.join(", "))
        }
    }
}

fn bounds_text(b: &Option<Bounds>) -> String {
    match b {
        None => "-".into(),
        Some(b) => format!(
            "[{:.3}, {:.3}, {:.3}] .. [{:.3}, {:.3}, {:.3}]",
            b.min.x, b.min.y, b.min.z, b.max.x, b.max.y, b.max.z
        ),
    }
}

/// The human-readable report.
pub fn text(info: &Info) -> String {
    let mut s = String::new();
    let mut line = |k: &str, v: String| s.push_str(&format!("{k:<16}{v}\n"));
    line("scene", format!("{} ({})", info.name, info.root));
    line("layout", info.layout_description.clone());
    line("poses", info.pose_source_description.clone());
    for (name, sp) in [("train", &info.train), ("test", &info.test)] {
        line(
            name,
            format!("{} frames (every {} of sequences {})", sp.frames, ordinal(sp.stride), sp.sequences.join(", ")),
        );
        line(&format!("{name} rgb"), intrinsics_text(&sp.intrinsics));
        if !sp.depth_intrinsics.is_empty() {
            line(&format!("{name} depth"), intrinsics_text(&sp.depth_intrinsics));
        }
    }
    line("depth", if info.depth { "yes (uint16 mm, 0 and 65535 invalid)".into() } else { "no".into() });
    line("camera bounds", bounds_text(&info.camera_bounds));
    line("scene bounds", bounds_text(&info.scene_bounds));
    if info.points > 0 {
        line("points", format!("{} (the sparse model's)", info.points));
    }
    line("skipped", format!("{} frames", info.skipped.len()));
    for sk in &info.skipped {
        s.push_str(&format!("  {} ({}): {}\n", sk.name, sk.split, sk.reason));
    }
    s
}

fn ordinal(n: usize) -> String {
    match n {
        1 => "frame".into(),
        2 => "2nd frame".into(),
        3 => "3rd frame".into(),
        n => format!("{n}th frame"),
    }
}
