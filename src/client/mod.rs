//! Client-side helpers shared by `wysiwyd send`, `wysiwyd densify` and the
//! bench client: load a frame from KITTI files or the synthetic generator,
//! and turn it into a core [`Frame`] or a wire [`proto::DensifyRequest`].

use anyhow::Context;
use clap::Args;
use std::path::PathBuf;
use std::time::{Duration, Instant};
use tonic::transport::Channel;
use wysiwyd_core::error::Result;
use wysiwyd_core::frame::{Frame, Instance, Options, Point};
use wysiwyd_core::geometry::kitti::{points_to_bytes, KittiCalib, KittiFrame, Label};
use wysiwyd_core::masks::encode_compressed;
use wysiwyd_core::sources::{coco, from_boxes};
use wysiwyd_proto as proto;

mod credentials;
mod percentile;
pub use credentials::{BearerToken, CredentialArgs, Credentials};
pub use percentile::percentile;

/// The gRPC client of `send` and the bench: a channel (TLS or plain) that
/// adds the bearer token, if any, to every call.
pub type GrpcClient =
    proto::densifier_client::DensifierClient<tonic::service::interceptor::InterceptedService<Channel, BearerToken>>;

/// Largest gRPC message a client sends or accepts (merged clouds of big frames).
pub const MAX_GRPC_MESSAGE: usize = wysiwyd_proto::MAX_MESSAGE_BYTES;

/// Connects to the service's gRPC address and waits until it is ready,
/// retrying every 250 ms for up to `timeout`: the service listens from the
/// moment it starts and answers UNAVAILABLE while its models load, so a
/// client that sends at once would be refused. Ready = grpc.health.v1 says
/// SERVING (a server without the health service counts as ready once it
/// accepts the connection). `credentials`: TLS and the bearer token (a
/// refused token ends the wait at once: retrying will not help).
pub async fn connect_grpc(url: &str, timeout: Duration, credentials: &Credentials) -> anyhow::Result<GrpcClient> {
    use tonic_health::pb::{health_check_response::ServingStatus, health_client::HealthClient, HealthCheckRequest};
    let until = Instant::now() + timeout;
    let endpoint = credentials.endpoint(url)?;
    loop {
        let why = match endpoint.connect().await {
            Ok(channel) => {
                let health = HealthClient::with_interceptor(channel.clone(), credentials.interceptor())
                    .check(HealthCheckRequest::default())
                    .await;
                let ready = match health {
                    Ok(r) => r.into_inner().status == ServingStatus::Serving as i32,
                    Err(s) if s.code() == tonic::Code::Unauthenticated => {
                        anyhow::bail!("{url} refused the call: {}", s.message())
                    }
                    Err(s) => s.code() == tonic::Code::Unimplemented,
                };
                if ready {
                    let c =
                        proto::densifier_client::DensifierClient::with_interceptor(channel, credentials.interceptor());
                    return Ok(c
                        .max_decoding_message_size(MAX_GRPC_MESSAGE)
                        .max_encoding_message_size(MAX_GRPC_MESSAGE));
                }
                "reachable but not ready (models loading or draining)".to_string()
            }
            Err(e) => error_chain(&e),
        };
        if Instant::now() >= until {
            anyhow::bail!("{url} not ready within {:.0} s: {why}", timeout.as_secs_f64());
        }
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
}

/// "transport error: invalid peer certificate: Expired" rather than just the outer words.
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut parts = vec![e.to_string()];
    let mut source = e.source();
    while let Some(s) = source {
        parts.push(s.to_string());
        source = s.source();
    }
    parts.join(": ")
}

/// A frame as a client has it: points, KITTI calibration, image size, masks,
/// and for pictures (`densify --plot`) the labelled boxes and the image file.
#[derive(Clone, Debug)]
pub struct SourceFrame {
    pub id: String,
    pub points: Vec<Point>,
    pub calib: KittiCalib,
    pub image_width: u32,
    pub image_height: u32,
    pub instances: Vec<Instance>,
    /// The `label_2` boxes (the synthetic frame's own labels); empty when there are none.
    pub labels: Vec<Label>,
    /// `image_2/<id>.png` when it exists.
    pub image: Option<PathBuf>,
}

/// Where frames come from: a KITTI folder with masks, or the synthetic generator.
#[derive(Args, Debug, Clone)]
pub struct SourceArgs {
    /// KITTI folder holding velodyne/, calib/, label_2/, image_2/ (e.g. ../shared/data/kitti/training).
    #[arg(long, env = "WYSIWYD_KITTI", conflicts_with = "reference")]
    pub kitti: Option<PathBuf>,

    /// KITTI frame id, e.g. 000001.
    #[arg(long, env = "WYSIWYD_FRAME", requires = "kitti")]
    pub frame: Option<String>,

    /// COCO json with the frame's masks: a dataset (the image whose file_name stem is the frame id) or
    /// a detector's results list (detectron2 / mmdetection `*.segm.json`: image_id = the frame number).
    #[arg(long, env = "WYSIWYD_MASKS", conflicts_with = "masks_from_boxes")]
    pub masks: Option<PathBuf>,

    /// Class names of a results list's category ids: `1=Car,2=Pedestrian` or a COCO dataset file
    /// whose `categories` name them. Without it a results list's classes are `category_<id>`.
    #[arg(long, env = "WYSIWYD_CATEGORIES", requires = "masks")]
    pub categories: Option<String>,

    /// Derive masks from the labelled 3D boxes (projected in-box lidar points, convex hull, dilated 2 px).
    /// These are derived masks, not segmenter output.
    #[arg(long, env = "WYSIWYD_MASKS_FROM_BOXES")]
    pub masks_from_boxes: bool,

    /// Use the canonical synthetic reference frame (~120k points, ~12 instances).
    #[arg(long, env = "WYSIWYD_REFERENCE")]
    pub reference: bool,
}

impl SourceArgs {
    pub fn load(&self) -> anyhow::Result<SourceFrame> {
        if self.reference {
            return Ok(reference());
        }
        let Some(root) = &self.kitti else {
            anyhow::bail!(
                "give --reference, or --kitti <dir> --frame <id> with --masks <coco.json> or --masks-from-boxes"
            );
        };
        let id = self.frame.as_deref().context("--kitti needs --frame <id>")?;
        let kf = KittiFrame::load(root, id)?;
        let instances = if let Some(path) = &self.masks {
            let mut file = coco::read_coco(path)?;
            if let Some(names) = &self.categories {
                file.name_categories(&coco::parse_categories(names)?);
            }
            coco::instances_for_frame(&file, id, kf.image_width, kf.image_height)
                .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?
        } else if self.masks_from_boxes {
            from_boxes::masks_from_boxes(&kf, from_boxes::DEFAULT_DILATE_PX).map_err(|e| anyhow::anyhow!("{e}"))?
        } else {
            anyhow::bail!("--kitti needs --masks <coco.json> or --masks-from-boxes");
        };
        let image = Some(root.join("image_2").join(format!("{id}.png"))).filter(|p| p.is_file());
        Ok(SourceFrame {
            id: kf.id,
            points: kf.points,
            calib: kf.calib,
            image_width: kf.image_width,
            image_height: kf.image_height,
            instances,
            labels: kf.labels,
            image,
        })
    }
}

/// The synthetic reference frame, with its segmenter-like (noisy) masks.
pub fn reference() -> SourceFrame {
    from_synth(wysiwyd_data::synth::reference_frame())
}

/// A synthetic frame as a client sees it: noisy masks and labels, no dense
/// truth; an in-memory rendering is not kept (only image files are drawn).
pub fn from_synth(f: wysiwyd_data::synth::SynthFrame) -> SourceFrame {
    let instances = f
        .instances
        .iter()
        .map(|i| Instance {
            id: u64::from(i.id),
            class_name: i.label.kind.clone(),
            score: i.score,
            mask: i.noisy.clone(),
        })
        .collect();
    SourceFrame {
        id: f.id,
        points: f.points,
        calib: f.calib,
        image_width: f.image_w,
        image_height: f.image_h,
        instances,
        labels: f.labels,
        image: None,
    }
}

impl SourceFrame {
    /// The core's frame (what `densify` runs offline).
    pub fn to_frame(&self, options: Options) -> Result<Frame> {
        Ok(Frame {
            frame_id: self.id.clone(),
            points: self.points.clone(),
            calib: self.calib.to_calibration()?,
            image_width: self.image_width,
            image_height: self.image_height,
            instances: self.instances.clone(),
            options,
        })
    }

    /// The wire request: packed points, KITTI calibration, masks as compressed COCO RLE.
    pub fn to_request(&self, options: proto::Options) -> proto::DensifyRequest {
        let (w, h) = (self.image_width, self.image_height);
        let instances = self
            .instances
            .iter()
            .map(|i| proto::Instance {
                id: i.id,
                class_name: i.class_name.clone(),
                score: i.score,
                mask: Some(proto::Mask {
                    kind: Some(proto::mask::Kind::Rle(proto::CocoRle {
                        size: vec![h, w],
                        counts_compressed: encode_compressed(&i.mask, w, h),
                        counts: vec![],
                    })),
                }),
            })
            .collect();
        proto::DensifyRequest {
            frame_id: self.id.clone(),
            points: points_to_bytes(&self.points),
            calibration: Some(proto::Calibration {
                kind: Some(proto::calibration::Kind::Kitti(proto::KittiCalibration {
                    p2: self.calib.p2.to_vec(),
                    r0_rect: self.calib.r0_rect.to_vec(),
                    tr_velo_to_cam: self.calib.tr_velo_to_cam.to_vec(),
                })),
            }),
            image_width: w,
            image_height: h,
            instances,
            options: Some(options),
        }
    }
}
