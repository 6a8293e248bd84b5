//! The sample format: one folder per split holding `index.json` and one raw
//! little-endian array per field (`NAME.bin`, C order, shape in the index),
//! items concatenated along the first axis with `*_offset` arrays
//! (`int64`, items + 1) marking where each item starts. numpy reads an
//! array with one `np.fromfile` and needs no zip or pickle; Rust writes it
//! streaming, frame by frame. Indices are stored as `int32` relative to
//! their item (the contract's meaning; the trainer widens them to `int64`
//! when it pads a batch). Layout: `train/README.md`.

use super::item::{IfstSample, InstanceSample, MeshSample};
use anyhow::Context;
use serde_json::{json, Value};
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

pub const FORMAT: &str = "wysiwyd-samples/1";

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Dtype {
    F32,
    I32,
    I64,
    U8,
}

impl Dtype {
    fn name(self) -> &'static str {
        match self {
            Dtype::F32 => "f32",
            Dtype::I32 => "i32",
            Dtype::I64 => "i64",
            Dtype::U8 => "u8",
        }
    }
}

struct Array {
    name: String,
    dtype: Dtype,
    width: usize,
    rows: u64,
    out: BufWriter<File>,
}

/// Columns of the per-item tables (documented in train/README.md).
pub const IFST_META: [&str; 10] =
    ["frame", "instance", "class", "frustum_len", "n", "frustum_fg", "ifst_tp", "ifst_fp", "ifst_fn", "mask_pixels"];
pub const MDC_META: [&str; 11] =
    ["frame", "instance", "class", "ifst_item", "kept", "t", "v0", "v1", "v2", "stride", "mask_pixels"];
pub const MDC_SCALAR: [&str; 5] = ["z_ref", "fx", "fy", "cx", "cy"];

/// Streams samples into a folder.
pub struct SampleWriter {
    dir: PathBuf,
    arrays: Vec<Array>,
    ifst_items: u64,
    ifst_rows: u64,
    mesh_items: u64,
    lidar_rows: u64,
    vertex_rows: [u64; 3],
}

fn layout() -> Vec<(String, Dtype, usize)> {
    let mut v: Vec<(String, Dtype, usize)> = vec![
        ("ifst_offset".into(), Dtype::I64, 1),
        ("ifst_meta".into(), Dtype::I32, IFST_META.len()),
        ("ifst_prior".into(), Dtype::F32, 4),
        ("ifst_xyz".into(), Dtype::F32, 3),
        ("ifst_uv".into(), Dtype::F32, 2),
        ("ifst_bin".into(), Dtype::I32, 1),
        ("ifst_nbr".into(), Dtype::I32, wysiwyd_core::contract::IFST_NEIGHBOURS),
        ("ifst_label".into(), Dtype::U8, 1),
        ("mdc_meta".into(), Dtype::I32, MDC_META.len()),
        ("mdc_scalar".into(), Dtype::F32, MDC_SCALAR.len()),
        ("lidar_offset".into(), Dtype::I64, 1),
        ("lidar_uv".into(), Dtype::F32, 2),
        ("lidar_depth".into(), Dtype::F32, 1),
        ("lidar_kde".into(), Dtype::F32, 1),
    ];
    for k in 0..3 {
        v.push((format!("v{k}_offset"), Dtype::I64, 1));
        v.push((format!("v{k}_uv"), Dtype::F32, 2));
        v.push((format!("v{k}_knn"), Dtype::I32, wysiwyd_core::contract::MDC_KNN));
        v.push((format!("v{k}_nbr"), Dtype::I32, wysiwyd_core::contract::MDC_NBR));
        v.push((format!("v{k}_nbr_valid"), Dtype::U8, wysiwyd_core::contract::MDC_NBR));
        if k > 0 {
            v.push((format!("v{k}_up"), Dtype::I32, wysiwyd_core::contract::MDC_UP));
            v.push((format!("v{k}_up_w"), Dtype::F32, wysiwyd_core::contract::MDC_UP));
        }
        v.push((format!("v{k}_pix"), Dtype::F32, 2));
        v.push((format!("v{k}_target"), Dtype::F32, 1));
        v.push((format!("v{k}_target_valid"), Dtype::U8, 1));
        v.push((format!("v{k}_boundary"), Dtype::U8, 1));
    }
    v.push(("v2_nearest_z".into(), Dtype::F32, 1));
    v
}

fn i32_of(v: usize) -> i32 {
    i32::try_from(v).unwrap_or(i32::MAX)
}

impl SampleWriter {
    /// Creates `dir` and one empty file per array (replacing earlier ones).
    pub fn create(dir: &Path) -> anyhow::Result<SampleWriter> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let mut arrays = Vec::new();
        for (name, dtype, width) in layout() {
            let path = dir.join(format!("{name}.bin"));
            let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
            arrays.push(Array { name, dtype, width, rows: 0, out: BufWriter::with_capacity(1 << 16, file) });
        }
        let mut w = SampleWriter {
            dir: dir.to_path_buf(),
            arrays,
            ifst_items: 0,
            ifst_rows: 0,
            mesh_items: 0,
            lidar_rows: 0,
            vertex_rows: [0; 3],
        };
        for name in ["ifst_offset", "lidar_offset", "v0_offset", "v1_offset", "v2_offset"] {
            w.put_i64(name, &[0])?;
        }
        Ok(w)
    }

    fn array(&mut self, name: &str, dtype: Dtype) -> anyhow::Result<&mut Array> {
        let a = self.arrays.iter_mut().find(|a| a.name == name).with_context(|| format!("no array {name}"))?;
        anyhow::ensure!(a.dtype == dtype, "array {name} is {}, not {}", a.dtype.name(), dtype.name());
        Ok(a)
    }

    fn put<T: Copy, const N: usize>(
        &mut self,
        name: &str,
        dtype: Dtype,
        vals: &[T],
        bytes: impl Fn(T) -> [u8; N],
    ) -> anyhow::Result<()> {
        let a = self.array(name, dtype)?;
        anyhow::ensure!(
            vals.len().is_multiple_of(a.width),
            "array {name}: {} values for width {}",
            vals.len(),
            a.width
        );
        for &v in vals {
            a.out.write_all(&bytes(v))?;
        }
        a.rows += (vals.len() / a.width) as u64;
        Ok(())
    }
    fn put_f32(&mut self, name: &str, vals: &[f32]) -> anyhow::Result<()> {
        self.put(name, Dtype::F32, vals, f32::to_le_bytes)
    }
    fn put_i32(&mut self, name: &str, vals: &[i32]) -> anyhow::Result<()> {
        self.put(name, Dtype::I32, vals, i32::to_le_bytes)
    }
    fn put_i64(&mut self, name: &str, vals: &[i64]) -> anyhow::Result<()> {
        self.put(name, Dtype::I64, vals, i64::to_le_bytes)
    }
    fn put_u8(&mut self, name: &str, vals: &[u8]) -> anyhow::Result<()> {
        self.put(name, Dtype::U8, vals, |v| [v])
    }
    /// Index rows (contract `int64`, always small) as `int32`.
    fn put_idx<const K: usize>(&mut self, name: &str, rows: &[[i64; K]]) -> anyhow::Result<()> {
        let flat: Vec<i32> = rows.iter().flatten().map(|&v| i32::try_from(v).unwrap_or(0)).collect();
        self.put_i32(name, &flat)
    }

    /// Appends one instance: its IFST item (if any), then its MDCNet item (if any).
    pub fn write(&mut self, s: &InstanceSample) -> anyhow::Result<()> {
        let Some(ifst) = &s.ifst else { return Ok(()) };
        let ifst_item = self.ifst_items;
        self.write_ifst(s, ifst)?;
        if let Some(m) = &s.mesh {
            self.write_mesh(s, m, ifst_item)?;
        }
        Ok(())
    }

    fn write_ifst(&mut self, s: &InstanceSample, x: &IfstSample) -> anyhow::Result<()> {
        let it = &x.item;
        let n = it.n.min(it.xyz.len()).min(it.uv.len()).min(it.bin.len()).min(it.nbr.len()).min(x.label.len());
        let [tp, fp, fneg] = s.ifst_confusion.map_or([-1; 3], |c| c.map(i32_of));
        let meta = [
            i32_of(s.frame as usize),
            i32_of(s.instance as usize),
            i32_of(s.class_id as usize),
            i32_of(x.frustum_len),
            i32_of(n),
            i32_of(x.frustum_fg),
            tp,
            fp,
            fneg,
            i32_of(s.mask_pixels),
        ];
        self.put_i32("ifst_meta", &meta)?;
        self.put_f32("ifst_prior", &it.prior)?;
        self.put_f32("ifst_xyz", &it.xyz.iter().take(n).flatten().copied().collect::<Vec<_>>())?;
        self.put_f32("ifst_uv", &it.uv.iter().take(n).flatten().copied().collect::<Vec<_>>())?;
        let bins: Vec<i32> = it.bin.iter().take(n).map(|&b| i32::try_from(b).unwrap_or(0)).collect();
        self.put_i32("ifst_bin", &bins)?;
        self.put_idx("ifst_nbr", it.nbr.get(..n).unwrap_or(&[]))?;
        self.put_u8("ifst_label", x.label.get(..n).unwrap_or(&[]))?;
        self.ifst_rows += n as u64;
        self.ifst_items += 1;
        let end = self.ifst_rows as i64;
        self.put_i64("ifst_offset", &[end])
    }

    fn write_mesh(&mut self, s: &InstanceSample, m: &MeshSample, ifst_item: u64) -> anyhow::Result<()> {
        let it = &m.item;
        let t = it.t.min(it.lidar_uv.len()).min(it.lidar_depth.len()).min(it.lidar_kde.len());
        let v: [usize; 3] = std::array::from_fn(|k| {
            let st = &it.stages[k];
            let mut n = it.v[k].min(st.uv.len()).min(st.knn.len()).min(st.nbr.len()).min(st.nbr_valid.len());
            n = n.min(m.target[k].len()).min(m.target_valid[k].len()).min(m.pix[k].len()).min(m.boundary[k].len());
            if k == 2 {
                n = n.min(m.nearest_z.len());
            }
            if k > 0 {
                n = n.min(st.up.len()).min(st.up_w.len());
            }
            n
        });
        let meta = [
            i32_of(s.frame as usize),
            i32_of(s.instance as usize),
            i32_of(s.class_id as usize),
            i32_of(ifst_item as usize),
            i32_of(m.kept),
            i32_of(t),
            i32_of(v[0]),
            i32_of(v[1]),
            i32_of(v[2]),
            i32_of(it.stride as usize),
            i32_of(s.mask_pixels),
        ];
        self.put_i32("mdc_meta", &meta)?;
        let [fx, fy, cx, cy] = m.intrinsics;
        self.put_f32("mdc_scalar", &[it.z_ref, fx, fy, cx, cy])?;
        self.put_f32("lidar_uv", &it.lidar_uv.iter().take(t).flatten().copied().collect::<Vec<_>>())?;
        self.put_f32("lidar_depth", it.lidar_depth.get(..t).unwrap_or(&[]))?;
        self.put_f32("lidar_kde", it.lidar_kde.get(..t).unwrap_or(&[]))?;
        self.lidar_rows += t as u64;
        let end = self.lidar_rows as i64;
        self.put_i64("lidar_offset", &[end])?;
        for (k, &n) in v.iter().enumerate() {
            let st = &it.stages[k];
            self.put_f32(&format!("v{k}_uv"), &st.uv.iter().take(n).flatten().copied().collect::<Vec<_>>())?;
            self.put_idx(&format!("v{k}_knn"), st.knn.get(..n).unwrap_or(&[]))?;
            self.put_idx(&format!("v{k}_nbr"), st.nbr.get(..n).unwrap_or(&[]))?;
            let nv: Vec<u8> = st.nbr_valid.iter().take(n).flatten().map(|&x| u8::from(x > 0.5)).collect();
            self.put_u8(&format!("v{k}_nbr_valid"), &nv)?;
            if k > 0 {
                self.put_idx(&format!("v{k}_up"), st.up.get(..n).unwrap_or(&[]))?;
                self.put_f32(&format!("v{k}_up_w"), &st.up_w.iter().take(n).flatten().copied().collect::<Vec<_>>())?;
            }
            self.put_f32(&format!("v{k}_pix"), &m.pix[k].iter().take(n).flatten().copied().collect::<Vec<_>>())?;
            self.put_f32(&format!("v{k}_target"), m.target[k].get(..n).unwrap_or(&[]))?;
            self.put_u8(&format!("v{k}_target_valid"), m.target_valid[k].get(..n).unwrap_or(&[]))?;
            self.put_u8(&format!("v{k}_boundary"), m.boundary[k].get(..n).unwrap_or(&[]))?;
            self.vertex_rows[k] += n as u64;
            let end = self.vertex_rows[k] as i64;
            self.put_i64(&format!("v{k}_offset"), &[end])?;
        }
        self.put_f32("v2_nearest_z", m.nearest_z.get(..v[2]).unwrap_or(&[]))?;
        self.mesh_items += 1;
        Ok(())
    }

    pub fn ifst_items(&self) -> u64 {
        self.ifst_items
    }
    pub fn mesh_items(&self) -> u64 {
        self.mesh_items
    }

    /// Flushes every array and writes `index.json` with `extra` merged in.
    pub fn finish(mut self, extra: Value) -> anyhow::Result<PathBuf> {
        let mut arrays = serde_json::Map::new();
        for a in &mut self.arrays {
            a.out.flush().with_context(|| format!("writing {}.bin", a.name))?;
            let shape = if a.width == 1 { json!([a.rows]) } else { json!([a.rows, a.width]) };
            arrays.insert(
                a.name.clone(),
                json!({"dtype": a.dtype.name(), "shape": shape, "file": format!("{}.bin", a.name)}),
            );
        }
        let mut index = json!({
            "format": FORMAT,
            "contract": wysiwyd_core::contract::CONTRACT,
            "counts": {
                "ifst_items": self.ifst_items,
                "ifst_rows": self.ifst_rows,
                "mesh_items": self.mesh_items,
                "lidar_rows": self.lidar_rows,
                "vertex_rows": self.vertex_rows,
            },
            "columns": {"ifst_meta": IFST_META, "mdc_meta": MDC_META, "mdc_scalar": MDC_SCALAR},
            "arrays": arrays,
        });
        if let (Some(obj), Value::Object(more)) = (index.as_object_mut(), extra) {
            obj.extend(more);
        }
        let path = self.dir.join("index.json");
        std::fs::write(&path, serde_json::to_string_pretty(&index)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::samples::item::{frame_samples, tests::frame, TruthKeeper};

    fn read(dir: &Path, name: &str) -> Vec<u8> {
        std::fs::read(dir.join(format!("{name}.bin"))).unwrap()
    }

    #[test]
    fn arrays_offsets_and_index_agree() {
        let f = frame();
        let samples = frame_samples(&f, &mut TruthKeeper, 0.0, wysiwyd_core::contract::Caps::DEFAULT).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let mut w = SampleWriter::create(dir.path()).unwrap();
        for s in samples.iter().chain(&samples) {
            w.write(s).unwrap();
        }
        assert_eq!((w.ifst_items(), w.mesh_items()), (2, 2));
        let index = w.finish(json!({"extra": 1})).unwrap();
        let v: Value = serde_json::from_str(&std::fs::read_to_string(index).unwrap()).unwrap();
        assert_eq!(v["format"], FORMAT);
        assert_eq!(v["extra"], 1);
        assert_eq!(v["arrays"]["ifst_nbr"]["shape"], json!([110, 16]));
        assert_eq!(v["arrays"]["v2_target"]["shape"], json!([288]));
        assert_eq!(v["arrays"]["mdc_meta"]["shape"], json!([2, MDC_META.len()]));
        // Offsets: 0, 55, 110 as int64 LE; labels 50 ones then 5 zeros, twice.
        let off: Vec<i64> = read(dir.path(), "ifst_offset")
            .chunks_exact(8)
            .map(|b| i64::from_le_bytes(b.try_into().unwrap()))
            .collect();
        assert_eq!(off, vec![0, 55, 110]);
        let labels = read(dir.path(), "ifst_label");
        assert_eq!(labels.len(), 110);
        assert_eq!(labels.iter().map(|&l| l as usize).sum::<usize>(), 100);
        let v2: Vec<i64> =
            read(dir.path(), "v2_offset").chunks_exact(8).map(|b| i64::from_le_bytes(b.try_into().unwrap())).collect();
        assert_eq!(v2, vec![0, 144, 288]);
        // Every array's bytes match its shape and dtype.
        for (name, info) in v["arrays"].as_object().unwrap() {
            let bytes = read(dir.path(), name).len() as u64;
            let shape: Vec<u64> = info["shape"].as_array().unwrap().iter().map(|x| x.as_u64().unwrap()).collect();
            let size = match info["dtype"].as_str().unwrap() {
                "u8" => 1,
                "f32" | "i32" => 4,
                _ => 8,
            };
            assert_eq!(bytes, shape.iter().product::<u64>() * size, "{name}");
        }
    }
}
