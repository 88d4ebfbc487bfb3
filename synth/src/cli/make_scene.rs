//! `synth make-scene`: generates the built-in procedural scene.

use std::path::PathBuf;

use anyhow::Result;

use crate::dataset::procedural::sensor::SensorConfig;
use crate::dataset::procedural::{self, MakeSceneConfig, OutputLayout};

#[derive(Clone, Debug, clap::Args)]
pub struct Args {
    /// Output folder (created; files of an earlier run are overwritten).
    #[arg(long)]
    pub out: PathBuf,
    /// Random seed: the same seed gives the same files, byte for byte.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image width in pixels.
    #[arg(long, default_value_t = procedural::DEFAULT_WIDTH)]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = procedural::DEFAULT_HEIGHT)]
    pub height: u32,
    /// Focal length in pixels [default: 525 x width / 640, the 7-Scenes RGB focal scaled].
    #[arg(long)]
    pub focal: Option<f64>,
    /// Training sequences.
    #[arg(long, default_value_t = procedural::DEFAULT_TRAIN_SEQUENCES)]
    pub train_sequences: u32,
    /// Test sequences.
    #[arg(long, default_value_t = procedural::DEFAULT_TEST_SEQUENCES)]
    pub test_sequences: u32,
    /// Frames per sequence (more frames sample the same paths more densely).
    #[arg(long, default_value_t = procedural::DEFAULT_FRAMES)]
    pub frames: u32,
    /// Colour rays per pixel per axis (1: the pixel centre, anti-aliased by the lens blur; 2
    /// gives 4 rays per pixel, ~3x slower).
    #[arg(long, default_value_t = procedural::DEFAULT_SAMPLES)]
    pub samples: u32,
    /// On-disk layout to write.
    #[arg(long, value_enum, default_value_t = OutputLayout::SevenScenes)]
    pub layout: OutputLayout,
    /// Turn off every sensor effect (lens blur, exposure drift, white balance, vignetting, noise).
    #[arg(long)]
    pub clean: bool,
    /// Exposure drift amplitude within a sequence (log gain) [default: 0.15].
    #[arg(long)]
    pub exposure_drift: Option<f64>,
    /// Spread of each sequence's per-channel white balance gain, relative [default: 0.04]. 0
    /// makes the default scene with every sequence at neutral white balance and nothing else
    /// changed (a control for the colour cast between the training and test paths).
    #[arg(long)]
    pub white_balance_spread: Option<f64>,
    /// Vignetting: relative brightness loss at the corners [default: 0.3].
    #[arg(long)]
    pub vignetting: Option<f64>,
    /// Read-noise standard deviation, linear [0, 1] units [default: 0.008].
    #[arg(long)]
    pub read_noise: Option<f64>,
    /// Lens blur standard deviation in pixels [default: 0.6].
    #[arg(long)]
    pub blur: Option<f64>,
}

impl Args {
    pub fn config(&self) -> MakeSceneConfig {
        let mut sensor = if self.clean { SensorConfig::clean() } else { SensorConfig::default() };
        if let Some(v) = self.exposure_drift {
            sensor.exposure_drift = v;
        }
        if let Some(v) = self.white_balance_spread {
            sensor.white_balance_spread = v;
        }
        if let Some(v) = self.vignetting {
            sensor.vignetting = v;
        }
        if let Some(v) = self.read_noise {
            sensor.read_noise = v;
        }
        if let Some(v) = self.blur {
            sensor.blur_sigma = v;
        }
        MakeSceneConfig {
            seed: self.seed,
            width: self.width,
            height: self.height,
            focal: self.focal,
            train_sequences: self.train_sequences,
            test_sequences: self.test_sequences,
            frames_per_sequence: self.frames,
            samples: self.samples,
            sensor,
            layout: self.layout,
            ..Default::default()
        }
    }
}

pub fn run(args: &Args) -> Result<()> {
    let config = args.config();
    config.validate()?;
    let total = (config.train_sequences + config.test_sequences) as u64 * config.frames_per_sequence as u64;
    let bar = indicatif::ProgressBar::new(total);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} frames ({eta})")
            .expect("valid progress template")
            .progress_chars("=> "),
    );
    bar.set_message("rendering");
    let report = procedural::make_scene_with_progress(&args.out, &config, &|| bar.inc(1))?;
    bar.finish_and_clear();
    let k = report.scene.intrinsics;
    println!(
        "wrote {} frames ({} train + {} test sequences, {}x{}, f {:.2}, seed {}) to {} in {:.1} s, {:.1} MB",
        report.frames.len(),
        config.train_sequences,
        config.test_sequences,
        k.width,
        k.height,
        k.fx,
        config.seed,
        report.out.display(),
        report.seconds,
        report.bytes as f64 / 1e6
    );
    Ok(())
}
