//! What `densify` and `densify-dataset` ask of the core and how they write
//! it: one set of flags, so both tools name, default and honour them alike.

use clap::Args;
use wysiwyd_core::frame::{Method, Options};
use wysiwyd_core::geometry::kitti::{points5_to_bytes, points_to_bytes};

/// `--method` for every tool that takes one.
pub fn parse_method(name: &str) -> anyhow::Result<Method> {
    Method::parse(name).ok_or_else(|| anyhow::anyhow!("unknown --method {name:?}: use {}", Method::choices()))
}

#[derive(Args, Clone, Debug)]
pub struct OutputArgs {
    /// Method: wysiwyd (IFST + MDCNet), nearest or ipbasic.
    #[arg(long, env = "WYSIWYD_METHOD", default_value = Method::default().name())]
    pub method: String,

    /// Write a fifth channel, 0 for real and 1 for virtual points (as MVP does). `densify-dataset`
    /// then writes to <out>/velodyne_5ch/, never velodyne/: a KITTI reader that takes N x 4
    /// (OpenPCDet's reshape(-1, 4)) would misread N x 5 silently. See the README for OpenPCDet.
    #[arg(long, env = "WYSIWYD_FLAG_CHANNEL")]
    pub flag_channel: bool,

    #[command(flatten)]
    pub stride: PixelStride,
}

/// `--pixel-stride`, for every tool that sets `options.pixel_stride`.
#[derive(Args, Clone, Copy, Debug, Default)]
pub struct PixelStride {
    /// 0: virtual points at the vertex lattice (at most --mdc-max-vertices per instance); k >= 1: one for every
    /// k-th mask pixel, depth filled in from the lattice (1 = every pixel).
    #[arg(long = "pixel-stride", env = "WYSIWYD_PIXEL_STRIDE", default_value_t = 0)]
    pub pixel_stride: u32,
}

impl OutputArgs {
    pub fn method(&self) -> anyhow::Result<Method> {
        parse_method(&self.method)
    }

    /// The frame options: the merged cloud is what gets written.
    pub fn options(&self, method: Method) -> Options {
        Options {
            method,
            deadline: None,
            return_merged: true,
            return_kept: false,
            pixel_stride: self.stride.pixel_stride,
            allow_degrade: false,
            min_confidence: None,
            edge_trim_px: None,
        }
    }

    /// The folder `densify-dataset` writes the clouds to under `--out`:
    /// `velodyne` (N x 4, what every KITTI loader reads) or, with a flag
    /// channel, `velodyne_5ch` (N x 5), a name no loader picks up by itself
    /// and that says what the files hold.
    pub fn cloud_folder(&self) -> &'static str {
        if self.flag_channel {
            "velodyne_5ch"
        } else {
            "velodyne"
        }
    }

    /// Floats per point in the written `.bin`.
    pub fn channels(&self) -> u64 {
        if self.flag_channel {
            5
        } else {
            4
        }
    }

    /// The merged cloud (x, y, z, intensity, flag) as the `.bin` bytes a
    /// KITTI reader takes: 4 channels, or 5 with `--flag-channel`.
    pub fn cloud_bytes(&self, merged: &[[f32; 5]]) -> Vec<u8> {
        if self.flag_channel {
            points5_to_bytes(merged)
        } else {
            let points: Vec<[f32; 4]> = merged.iter().map(|p| [p[0], p[1], p[2], p[3]]).collect();
            points_to_bytes(&points)
        }
    }
}
