//! `wysiwyd densify-dataset` on a folder: .bin files a KITTI reader takes,
//! originals first and unchanged, virtual points marked, resumable.

use std::path::Path;
use std::process::Command;
use wysiwyd_data::synth::{write_dataset, Split, SynthConfig};
mod common;
use common::kitti_dir;

fn wysiwyd(args: &[&str]) -> (bool, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_wysiwyd")).args(args).env("RUST_LOG", "warn").output().unwrap();
    let text = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    (out.status.success(), text)
}

fn floats(p: &Path) -> Vec<f32> {
    std::fs::read(p).unwrap().chunks_exact(4).map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]])).collect()
}

/// Checks every output cloud against its input: originals first, bit for bit; virtual points after.
/// N x 4 clouds are in `velodyne/`, N x 5 ones only in `velodyne_5ch/`: OpenPCDet's
/// KITTI loader reads `velodyne/<id>.bin` as `np.fromfile(f, np.float32).reshape(-1, 4)`,
/// which takes N x 5 rows without a word.
fn check_outputs(input: &Path, out: &Path, ids: &[&str], channels: usize, intensity: f32) -> usize {
    let folder = if channels == 5 { "velodyne_5ch" } else { "velodyne" };
    if channels == 5 {
        assert!(!out.join("velodyne").exists(), "5-channel clouds under velodyne/ would be misread as N x 4");
    }
    let mut added = 0;
    for id in ids {
        let bytes = std::fs::read(out.join(format!("{folder}/{id}.bin"))).unwrap();
        assert_eq!(bytes.len() % (4 * channels), 0, "{id}");
        let got = floats(&out.join(format!("{folder}/{id}.bin")));
        let orig = floats(&input.join(format!("velodyne/{id}.bin")));
        let n = orig.len() / 4;
        let rows: Vec<&[f32]> = got.chunks_exact(channels).collect();
        assert!(rows.len() >= n, "{id}");
        for (i, r) in rows.iter().take(n).enumerate() {
            assert_eq!(
                r[..4].iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                orig[4 * i..4 * i + 4].iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "{id} point {i}"
            );
            if channels == 5 {
                assert_eq!(r[4], 0.0);
            }
        }
        for r in &rows[n..] {
            assert_eq!(r[3], intensity, "{id}");
            if channels == 5 {
                assert_eq!(r[4], 1.0);
            }
        }
        added += rows.len() - n;
    }
    added
}

#[test]
fn kitti_folder_is_densified_and_resumable() {
    let Some(kitti) = kitti_dir() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("out");
    let args = [
        "densify-dataset",
        "--kitti",
        kitti.to_str().unwrap(),
        "--masks-from-boxes",
        "--method",
        "nearest",
        "--flag-channel",
        "--virtual-intensity",
        "0.25",
        "--out",
        out.to_str().unwrap(),
    ];
    let (ok, text) = wysiwyd(&args);
    assert!(ok, "{text}");
    assert!(text.contains("3 done, 0 skipped"), "{text}");
    let ids = ["000000", "000001", "000008"];
    assert!(check_outputs(&kitti, &out, &ids, 5, 0.25) > 0);
    // A second run skips everything.
    let (ok, text) = wysiwyd(&args);
    assert!(ok && text.contains("0 done, 3 skipped"), "{text}");
    // An interrupted frame (output missing, temp file left) is redone; --overwrite redoes all.
    let v = out.join("velodyne_5ch");
    std::fs::remove_file(v.join("000001.bin")).unwrap();
    std::fs::write(v.join(".000001.bin.tmp"), [1u8; 7]).unwrap();
    let (ok, text) = wysiwyd(&args);
    assert!(ok && text.contains("1 done, 2 skipped"), "{text}");
    assert!(!v.join(".000001.bin.tmp").exists());
    check_outputs(&kitti, &out, &ids, 5, 0.25);
    let mut over = args.to_vec();
    over.push("--overwrite");
    let (ok, text) = wysiwyd(&over);
    assert!(ok && text.contains("3 done, 0 skipped"), "{text}");
}

#[test]
fn synthetic_folder_with_coco_masks_and_a_failing_frame() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("synth");
    write_dataset(&data, &SynthConfig { frames: 2, seed: 4, split: Split::Val, images: false, jobs: 0 }).unwrap();
    // Frame 000001 loses its masks: it fails with its id and reason, the other is still written.
    std::fs::remove_file(data.join("masks/000001.json")).unwrap();
    let out = tmp.path().join("out");
    let (ok, text) = wysiwyd(&[
        "densify-dataset",
        "--kitti",
        data.to_str().unwrap(),
        "--masks",
        data.join("masks").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok, "a failed frame must fail the run:\n{text}");
    assert!(text.contains("1 done, 0 skipped, 1 failed") && text.contains("failed 000001"), "{text}");
    assert!(check_outputs(&data, &out, &["000000"], 4, 0.0) > 0);
    assert!(!out.join("velodyne/000001.bin").exists());
}

/// Two shards run as two processes at once write the same files, byte for
/// byte, as one run over the whole folder; each shard does its own frames
/// (round-robin over the sorted ids) and a rerun of a shard skips them.
/// `nearest` keeps the bytes independent of how instances were batched.
#[test]
fn two_shards_write_what_one_run_writes() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("synth");
    write_dataset(&data, &SynthConfig { frames: 4, seed: 5, split: Split::Val, images: false, jobs: 0 }).unwrap();
    let (whole, sharded) = (tmp.path().join("whole"), tmp.path().join("sharded"));
    let args = |out: &Path| -> Vec<String> {
        let s = |p: &Path| p.to_str().unwrap().to_string();
        ["densify-dataset", "--kitti", &s(&data), "--masks", &s(&data.join("masks")), "--method", "nearest"]
            .iter()
            .map(|a| a.to_string())
            .chain(["--out".to_string(), s(out)])
            .collect()
    };
    let spawn = |extra: &[&str], env: Option<(&str, &str)>| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_wysiwyd"));
        c.args(args(&sharded)).args(extra).env("RUST_LOG", "warn");
        if let Some((k, v)) = env {
            c.env(k, v);
        }
        c.stdout(std::process::Stdio::piped()).stderr(std::process::Stdio::piped()).spawn().unwrap()
    };
    // Shard 0 by flag; shard 1 as a Kubernetes Indexed Job would run it, its index in the environment.
    let a = spawn(&["--shard", "0/2", "--log-format", "json"], None);
    let b = spawn(&["--shards", "2", "--shard-index-env", "JOB_COMPLETION_INDEX"], Some(("JOB_COMPLETION_INDEX", "1")));
    let (ok, text) = wysiwyd(&args(&whole).iter().map(String::as_str).collect::<Vec<_>>());
    assert!(ok && text.contains("4 done, 0 skipped"), "{text}");
    for (shard, child) in [(0, a), (1, b)] {
        let out = child.wait_with_output().unwrap();
        let text = format!("{}\n{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success(), "shard {shard}: {text}");
        assert!(
            text.contains(&format!("shard {shard}/2: 2 of 4 frames")) && text.contains("2 done, 0 skipped"),
            "{text}"
        );
    }
    for id in ["000000", "000001", "000002", "000003"] {
        let (w, s) = (whole.join(format!("velodyne/{id}.bin")), sharded.join(format!("velodyne/{id}.bin")));
        assert!(
            std::fs::read(&w).unwrap() == std::fs::read(&s).unwrap(),
            "{id} differs between one run and two shards"
        );
    }
    assert!(check_outputs(&data, &sharded, &["000000", "000001", "000002", "000003"], 4, 0.0) > 0);
    // A rerun of shard 1 finds its frames (000001, 000003) done.
    let mut rerun = args(&sharded);
    rerun.extend(["--shard".into(), "1/2".into()]);
    let (ok, text) = wysiwyd(&rerun.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(ok && text.contains("0 done, 2 skipped"), "{text}");
    // A shard index out of range is refused before any work.
    let (ok, text) = wysiwyd(
        &[&args(&sharded)[..], &["--shard".into(), "2/2".into()]]
            .concat()
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
    );
    assert!(!ok && text.contains("below the count"), "{text}");
}

/// A full disk while a frame is written: writes into `/dev/full` fail
/// with ENOSPC, so a frame's temp file made a link to it is a full disk
/// for that frame alone. The frame fails with a plain error, leaves no
/// finished `.bin` and no temp file; the other frame is written; the run
/// exits non-zero.
#[cfg(target_os = "linux")]
#[test]
fn a_full_disk_fails_the_frame_plainly_and_leaves_no_bin() {
    if !Path::new("/dev/full").exists() {
        println!("SKIP: no /dev/full");
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("synth");
    write_dataset(&data, &SynthConfig { frames: 2, seed: 6, split: Split::Val, images: false, jobs: 0 }).unwrap();
    let out = tmp.path().join("out");
    let clouds = out.join("velodyne");
    std::fs::create_dir_all(&clouds).unwrap();
    std::os::unix::fs::symlink("/dev/full", clouds.join(".000000.bin.tmp")).unwrap();
    let (ok, text) = wysiwyd(&[
        "densify-dataset",
        "--kitti",
        data.to_str().unwrap(),
        "--masks",
        data.join("masks").to_str().unwrap(),
        "--method",
        "nearest",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(!ok, "a frame that could not be written must fail the run:\n{text}");
    assert!(text.contains("1 done, 0 skipped, 1 failed") && text.contains("failed 000000"), "{text}");
    assert!(text.contains("No space left on device") && text.contains("the disk is full"), "{text}");
    assert!(!clouds.join("000000.bin").exists(), "a .bin was left for the frame that failed to write");
    assert!(std::fs::symlink_metadata(clouds.join(".000000.bin.tmp")).is_err(), "the temp file was left");
    assert!(check_outputs(&data, &out, &["000001"], 4, 0.0) > 0);
}
