//! `wysiwyd densify-dataset`: a whole KITTI folder through the in-process
//! core, as `wysiwyd densify` does one frame, writing `<out>/velodyne/<id>.bin`
//! (N x 4) that OpenPCDet and mmdetection3d read unchanged. With
//! `--flag-channel` the N x 5 clouds go to `<out>/velodyne_5ch/` instead, so
//! a loader that reads N x 4 from `velodyne/` cannot misread them silently
//! (OpenPCDet needs the config change the README gives).
//!
//! Resumable: each frame is written to `<out>/<folder>/.<id>.bin.tmp` and
//! renamed into place, so a `<id>.bin` is always complete and is skipped by
//! the next run (unless `--overwrite`); a leftover temp file from an
//! interrupted run is simply redone. Frames run `--in-flight` (3) at a time so
//! that loading and preprocessing of some overlap inference of others.
//! A failing frame is reported with its id and reason and the run goes on;
//! the command exits non-zero at the end when any failed.
//!
//! Sharding (`--shard i/n`, or `--shards n --shard-index-env
//! JOB_COMPLETION_INDEX` for a Kubernetes Indexed Job): the frame ids are
//! sorted and frame `k` of that list goes to shard `k mod n`. Round-robin
//! rather than contiguous blocks because neighbouring KITTI ids come from
//! the same drive and look alike (density, object count), so blocks would
//! give shards of unequal cost; round-robin spreads every drive over every
//! shard, and a frame's shard depends only on its position, so `n`
//! processes over one folder write exactly the files one run writes, and a
//! rerun of any shard skips what it finished.

use super::core_args::{CoreArgs, Density};
use super::output_args::OutputArgs;
use crate::client::SourceArgs;
use anyhow::{bail, Context};
use clap::Args;
use futures::StreamExt;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use wysiwyd_core::frame::Method;
use wysiwyd_core::{Core, RequestTiming};
use wysiwyd_data::eval::dataset::frame_ids;

#[derive(Args, Debug)]
pub struct DensifyDatasetArgs {
    /// KITTI folder with velodyne/, calib/, label_2/, image_2/.
    #[arg(long, env = "WYSIWYD_KITTI")]
    pub kitti: PathBuf,

    /// COCO json: a folder of <id>.json (as `wysiwyd synth` writes) or one file for all frames, a
    /// dataset or a detector's results list (image_id = the frame number).
    #[arg(long, conflicts_with = "masks_from_boxes", required_unless_present = "masks_from_boxes")]
    pub masks: Option<PathBuf>,

    /// Class names of a results list's category ids: `1=Car,2=Pedestrian` or a COCO dataset file
    /// whose `categories` name them (default: `category_<id>`).
    #[arg(long, requires = "masks")]
    pub categories: Option<String>,

    /// Derive masks from the labelled 3D boxes (projected in-box lidar points, convex hull, dilated 2 px).
    #[arg(long)]
    pub masks_from_boxes: bool,

    /// Output folder; the clouds go to <out>/velodyne/<id>.bin (<out>/velodyne_5ch/ with --flag-channel).
    #[arg(long)]
    pub out: PathBuf,

    #[command(flatten)]
    pub output: OutputArgs,

    /// Redo frames whose output already exists.
    #[arg(long)]
    pub overwrite: bool,

    /// Frame ids, repeated or comma-separated (default: every frame in velodyne/).
    #[arg(long = "frame", value_delimiter = ',')]
    pub frame_ids: Vec<String>,

    /// Use only the first N frames (of the sorted ids, before sharding).
    #[arg(long)]
    pub frames: Option<usize>,

    /// Process only shard i of n (0-based): the k-th of the sorted frame ids belongs to shard k mod n.
    #[arg(long, env = "WYSIWYD_SHARD", value_name = "I/N", conflicts_with = "shard_index_env")]
    pub shard: Option<Shard>,

    /// Shard count, with --shard-index-env giving the index.
    #[arg(long, env = "WYSIWYD_SHARDS", requires = "shard_index_env")]
    pub shards: Option<usize>,

    /// Environment variable that holds this process's shard index, e.g. JOB_COMPLETION_INDEX (a
    /// Kubernetes Indexed Job sets it); needs --shards.
    #[arg(long, env = "WYSIWYD_SHARD_INDEX_ENV", requires = "shards")]
    pub shard_index_env: Option<String>,

    /// Frames processed at once: loading and preprocessing of some overlap inference of others
    /// (on 2 cores, 20 synthetic frames: 12.3 frames/s at 1, 16.6 at 2, 19.8 at 3, 20.4 at 4).
    #[arg(long, default_value_t = 3)]
    pub in_flight: usize,

    #[command(flatten)]
    pub core: CoreArgs,
}

/// Shard `index` of `count` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub fn new(index: usize, count: usize) -> anyhow::Result<Shard> {
        if count == 0 || index >= count {
            bail!(
                "shard {index}/{count}: the index must be below the count, from 0/1 to {}/{}",
                count.max(1) - 1,
                count.max(1)
            );
        }
        Ok(Shard { index, count })
    }

    /// This shard's frames of the sorted ids, in order: every `count`-th from `index`.
    pub fn select<T>(self, sorted: Vec<T>) -> Vec<T> {
        sorted.into_iter().enumerate().filter(|(k, _)| k % self.count == self.index).map(|(_, t)| t).collect()
    }
}

impl std::str::FromStr for Shard {
    type Err = anyhow::Error;

    fn from_str(s: &str) -> anyhow::Result<Shard> {
        let (i, n) = s.split_once('/').with_context(|| format!("shard {s:?}: expected I/N, e.g. 0/4"))?;
        let parse = |v: &str, what: &str| {
            v.trim().parse::<usize>().with_context(|| format!("shard {s:?}: the {what} {v:?} is not a whole number"))
        };
        Shard::new(parse(i, "index")?, parse(n, "count")?)
    }
}

/// The shard this process runs, if any: `--shard`, or `--shards` with the
/// index read from the environment variable `--shard-index-env` names.
fn shard_of(args: &DensifyDatasetArgs) -> anyhow::Result<Option<Shard>> {
    if let Some(s) = args.shard {
        return Ok(Some(s));
    }
    let (Some(count), Some(var)) = (args.shards, &args.shard_index_env) else { return Ok(None) };
    let raw = std::env::var(var).with_context(|| format!("--shard-index-env {var}: the variable is not set"))?;
    let index = raw.trim().parse().with_context(|| format!("--shard-index-env {var}: {raw:?} is not an index"))?;
    Shard::new(index, count).map(Some)
}

/// What happened to one frame.
enum Outcome {
    Done { virtual_points: usize },
    Skipped,
    Failed(String),
}

fn temp_path(dir: &Path, id: &str) -> PathBuf {
    dir.join(format!(".{id}.bin.tmp"))
}

/// Whether `path` is a finished output for the input cloud at `input`: a
/// whole number of points of `channels` floats, at least as many as the input.
fn complete(path: &Path, input: &Path, channels: u64) -> bool {
    let (Ok(out), Ok(inp)) = (std::fs::metadata(path), std::fs::metadata(input)) else { return false };
    let row = 4 * channels;
    out.len() % row == 0 && out.len() / row >= inp.len() / 16
}

/// The frame's masks argument as `densify` takes it: `<dir>/<id>.json` for a folder.
fn source_for(args: &DensifyDatasetArgs, id: &str) -> SourceArgs {
    let masks = args.masks.as_ref().map(|p| if p.is_dir() { p.join(format!("{id}.json")) } else { p.clone() });
    SourceArgs {
        kitti: Some(args.kitti.clone()),
        frame: Some(id.to_string()),
        masks,
        categories: args.categories.clone(),
        masks_from_boxes: args.masks_from_boxes,
        reference: false,
    }
}

/// Writes `bytes` to `path` through a temp file, synced, and a rename, so
/// `path` is never partial (not even after a power cut). A write that
/// fails (a full disk: ENOSPC) removes its temp file and says so plainly.
fn write_atomic(dir: &Path, id: &str, path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    use std::io::Write as _;
    let tmp = temp_path(dir, id);
    let written = std::fs::File::create(&tmp).and_then(|mut f| {
        f.write_all(bytes)?;
        f.sync_all()
    });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        let hint = if e.kind() == std::io::ErrorKind::StorageFull {
            " (the disk is full: free space and rerun; finished frames are skipped)"
        } else {
            ""
        };
        bail!("writing {} ({} bytes): {e}{hint}; no {} was written", tmp.display(), bytes.len(), path.display());
    }
    std::fs::rename(&tmp, path).with_context(|| format!("renaming {} to {}", tmp.display(), path.display()))
}

async fn one_frame(core: &Core, args: &DensifyDatasetArgs, method: Method, dir: &Path, id: String) -> Outcome {
    let path = dir.join(format!("{id}.bin"));
    let channels = args.output.channels();
    let input = args.kitti.join("velodyne").join(format!("{id}.bin"));
    if !args.overwrite && complete(&path, &input, channels) {
        return Outcome::Skipped;
    }
    let source = source_for(args, &id);
    let options = args.output.options(method);
    let loaded = tokio::task::spawn_blocking(move || -> anyhow::Result<wysiwyd_core::frame::Frame> {
        let s = source.load()?;
        s.to_frame(options).map_err(|e| anyhow::anyhow!("{e}"))
    })
    .await;
    let frame = match loaded {
        Ok(Ok(f)) => f,
        Ok(Err(e)) => return Outcome::Failed(format!("loading: {e:#}")),
        Err(e) => return Outcome::Failed(format!("loading: {e}")),
    };
    let real = frame.points.len();
    let result = match core.densify(frame, RequestTiming::now()).await {
        Ok(r) => r,
        Err(e) => return Outcome::Failed(format!("densify: {e}")),
    };
    let merged = result.merged.unwrap_or_default();
    let virtual_points = merged.len().saturating_sub(real);
    let output = args.output.clone();
    let (dir, path2, id2) = (dir.to_path_buf(), path.clone(), id.clone());
    let written = tokio::task::spawn_blocking(move || -> anyhow::Result<()> {
        let bytes = output.cloud_bytes(&merged);
        write_atomic(&dir, &id2, &path2, &bytes)
    })
    .await;
    match written {
        Ok(Ok(())) => Outcome::Done { virtual_points },
        Ok(Err(e)) => Outcome::Failed(format!("{e:#}")),
        Err(e) => Outcome::Failed(format!("writing: {e}")),
    }
}

pub async fn run(args: DensifyDatasetArgs) -> anyhow::Result<()> {
    let started = std::time::Instant::now();
    let method = args.output.method()?;
    let shard = shard_of(&args)?;
    let mut ids = if args.frame_ids.is_empty() { frame_ids(&args.kitti)? } else { args.frame_ids.clone() };
    ids.sort();
    ids.dedup();
    if let Some(n) = args.frames {
        ids.truncate(n);
    }
    if ids.is_empty() {
        bail!("no frames in {}", args.kitti.join("velodyne").display());
    }
    let all = ids.len();
    if let Some(s) = shard {
        ids = s.select(ids);
        eprintln!("densify-dataset: shard {}/{}: {} of {all} frames", s.index, s.count, ids.len());
        if ids.is_empty() {
            println!("densify-dataset: 0 done, 0 skipped, 0 failed (shard {}/{} has no frames)", s.index, s.count);
            return Ok(());
        }
    }
    let dir = args.out.join(args.output.cloud_folder());
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let core = Core::start(args.core.to_config(Density::Trained)).await.map_err(|e| anyhow::anyhow!("{e}"))?;
    eprintln!(
        "densify-dataset: {} frames from {}, method {}, {} in flight; core {}",
        ids.len(),
        args.kitti.display(),
        method.name(),
        args.in_flight.max(1),
        core.served_by()
    );
    let work_started = std::time::Instant::now();
    let bar = indicatif::ProgressBar::new(ids.len() as u64);
    bar.set_style(
        indicatif::ProgressStyle::with_template("{bar:40} {pos}/{len} frames, {per_sec}, eta {eta} {msg}")
            .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let args = Arc::new(args);
    let outcomes: Vec<(String, Outcome)> = futures::stream::iter(ids.iter().cloned())
        .map(|id| {
            let (core, args, dir, bar) = (&core, args.clone(), dir.clone(), bar.clone());
            async move {
                let o = one_frame(core, &args, method, &dir, id.clone()).await;
                if let Outcome::Failed(why) = &o {
                    bar.println(format!("frame {id} failed: {why}"));
                }
                bar.inc(1);
                (id, o)
            }
        })
        .buffer_unordered(args.in_flight.max(1))
        .collect()
        .await;
    bar.finish_and_clear();
    core.shutdown().await;
    let (mut done, mut skipped, mut added) = (0usize, 0usize, 0usize);
    let mut failed: Vec<(String, String)> = Vec::new();
    for (id, o) in outcomes {
        match o {
            Outcome::Done { virtual_points } => {
                done += 1;
                added += virtual_points;
            }
            Outcome::Skipped => skipped += 1,
            Outcome::Failed(why) => failed.push((id, why)),
        }
    }
    failed.sort();
    let secs = started.elapsed().as_secs_f64();
    let work_secs = work_started.elapsed().as_secs_f64();
    println!(
        "densify-dataset: {done} done, {skipped} skipped, {} failed (skipped = already written); {added} virtual points \
         added; {secs:.2} s wall ({:.2} s after the core started), {:.2} frames/s done; wrote {}",
        failed.len(),
        work_secs,
        done as f64 / work_secs.max(1e-9),
        dir.display()
    );
    for (id, why) in &failed {
        println!("  failed {id}: {why}");
    }
    if !failed.is_empty() {
        bail!("{} of {} frames failed", failed.len(), ids.len());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_split_the_sorted_ids_round_robin() {
        let ids: Vec<u32> = (0..7).collect();
        let shards: Vec<Vec<u32>> = (0..3).map(|i| Shard::new(i, 3).unwrap().select(ids.clone())).collect();
        assert_eq!(shards, vec![vec![0, 3, 6], vec![1, 4], vec![2, 5]]);
        assert_eq!(Shard::new(0, 1).unwrap().select(ids.clone()), ids);
        assert_eq!("2/4".parse::<Shard>().unwrap(), Shard { index: 2, count: 4 });
        for bad in ["4/4", "1/0", "x/2", "3", "-1/2", ""] {
            assert!(bad.parse::<Shard>().is_err(), "{bad:?}");
        }
    }
}
