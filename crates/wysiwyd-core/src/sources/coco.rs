//! COCO instances JSON, as detectors and segmenters write it, and the bridge
//! from one image's annotations to the pipeline's [`Instance`]s.
//!
//! Two shapes are read (by [`read_coco`] / [`parse_coco`]):
//! - a COCO **dataset** `{"images", "annotations", "categories"}`: an image
//!   is matched to a frame by its `file_name` stem (`000001.png` -> `000001`);
//! - a COCO **results** list, the bare `[{"image_id", "category_id",
//!   "segmentation", "score"}, ...]` detectron2 and mmdetection write
//!   (`*.segm.json`): `image_id` is matched to the frame id read as a number
//!   (`000001` -> 1; a string image id of digits works too). It has no image
//!   sizes (the frame's are used) and no category names: each category is
//!   named `category_<id>` until [`CocoFile::name_categories`] gives the
//!   real ones (the CLI's `--categories 1=Car,2=Pedestrian` or a COCO
//!   dataset file's `categories`, see [`parse_categories`]). Instance ids
//!   are the entries' `id` when present, else their position in the list.

use crate::config::Limits;
use crate::error::{Error, Result};
use crate::frame::Instance;
use crate::masks::{decode_rle_within, encode_compressed, rasterize_polygons_within, Mask, RleCounts};
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, HashSet};
use std::path::Path;

#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct CocoFile {
    #[serde(default)]
    pub images: Vec<CocoImage>,
    #[serde(default)]
    pub annotations: Vec<CocoAnnotation>,
    #[serde(default)]
    pub categories: Vec<CocoCategory>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoImage {
    pub id: u64,
    pub file_name: String,
    pub width: u32,
    pub height: u32,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    pub id: u64,
    pub name: String,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoAnnotation {
    pub id: u64,
    pub image_id: u64,
    pub category_id: u64,
    pub segmentation: Segmentation,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f64>,
    /// `[x, y, width, height]`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bbox: Option<[f64; 4]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub area: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub iscrowd: Option<u8>,
    /// Not COCO: the synthetic-data generator stores the noise-free mask here
    /// next to the noisy `segmentation` a real segmenter would have given.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clean_segmentation: Option<Segmentation>,
}

/// A COCO segmentation: an RLE object or a list of polygons.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Segmentation {
    Rle(CocoRle),
    Polygons(Vec<Vec<f32>>),
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CocoRle {
    /// `[height, width]`.
    pub size: Vec<u32>,
    pub counts: CocoCounts,
}

/// `counts` is pycocotools' compressed string, or plain run lengths
/// (what COCO uses for `iscrowd` annotations).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CocoCounts {
    Compressed(String),
    Uncompressed(Vec<u32>),
}

impl Segmentation {
    /// Decode against an image of `image_w` x `image_h`. Error fields are
    /// relative (`size`, `counts`, `[1]` for the second polygon, ...).
    ///
    /// A mask whose box is above the server's `limits.max_mask_box_pixels`
    /// is refused before its crop is allocated: a file is input too, and a
    /// huge image size with a few long runs (or one big polygon) would
    /// otherwise allocate gigabytes.
    pub fn decode(&self, image_w: u32, image_h: u32) -> Result<Mask> {
        let max_box = Limits::default().max_mask_box_pixels;
        match self {
            Segmentation::Rle(rle) => {
                let counts = match &rle.counts {
                    CocoCounts::Compressed(s) => RleCounts::Compressed(s),
                    CocoCounts::Uncompressed(c) => RleCounts::Uncompressed(c),
                };
                decode_rle_within(&rle.size, counts, image_w, image_h, max_box).map_err(|mut e| {
                    // Both forms live in the one JSON field `counts`.
                    if e.field == "counts_compressed" {
                        e.field = "counts".into();
                    }
                    e
                })
            }
            Segmentation::Polygons(p) => rasterize_polygons_within(p, image_w, image_h, max_box).map_err(|mut e| {
                // `polygons[1].xy[3]` -> `[1][3]`: the JSON has no named levels.
                e.field = e.field.replacen("polygons", "", 1).replacen(".xy", "", 1);
                e
            }),
        }
    }

    /// A compressed RLE of `mask` on an `image_w` x `image_h` image.
    pub fn from_mask(mask: &Mask, image_w: u32, image_h: u32) -> Segmentation {
        Segmentation::Rle(CocoRle {
            size: vec![image_h, image_w],
            counts: CocoCounts::Compressed(encode_compressed(mask, image_w, image_h)),
        })
    }
}

/// One entry of a COCO results list.
#[derive(Deserialize)]
struct CocoResult {
    #[serde(default)]
    id: Option<u64>,
    image_id: ImageId,
    category_id: u64,
    segmentation: Segmentation,
    #[serde(default)]
    score: Option<f64>,
    #[serde(default)]
    bbox: Option<[f64; 4]>,
}

/// A results list's `image_id`: COCO's integer, or a string of digits.
#[derive(Deserialize)]
#[serde(untagged)]
enum ImageId {
    Number(u64),
    Text(String),
}

/// Either shape of COCO json.
#[derive(Deserialize)]
#[serde(untagged)]
enum AnyCoco {
    Results(Vec<CocoResult>),
    Dataset(CocoFile),
}

/// A results list as a dataset: one image per `image_id` with no file name
/// and no size (0 x 0: the frame's), categories named `category_<id>`.
fn from_results(results: Vec<CocoResult>) -> anyhow::Result<CocoFile> {
    let mut coco = CocoFile::default();
    let mut images = HashSet::new();
    let mut categories = HashSet::new();
    for (i, r) in results.into_iter().enumerate() {
        let image_id = match r.image_id {
            ImageId::Number(n) => n,
            ImageId::Text(t) => t.parse().with_context(|| format!("[{i}].image_id {t:?} is not a frame number"))?,
        };
        if images.insert(image_id) {
            coco.images.push(CocoImage { id: image_id, file_name: String::new(), width: 0, height: 0 });
        }
        if categories.insert(r.category_id) {
            coco.categories.push(CocoCategory { id: r.category_id, name: format!("category_{}", r.category_id) });
        }
        coco.annotations.push(CocoAnnotation {
            id: r.id.unwrap_or(i as u64),
            image_id,
            category_id: r.category_id,
            segmentation: r.segmentation,
            score: r.score,
            bbox: r.bbox,
            area: None,
            iscrowd: None,
            clean_segmentation: None,
        });
    }
    Ok(coco)
}

/// Parses either shape (see the module docs).
pub fn parse_coco(text: &str) -> anyhow::Result<CocoFile> {
    let trimmed = text.trim_start();
    if trimmed.starts_with('[') {
        // Parsed strictly as a list, so an error names the entry at fault.
        let results: Vec<CocoResult> = serde_json::from_str(text).context("a COCO results list")?;
        return from_results(results);
    }
    match serde_json::from_str::<AnyCoco>(text) {
        Ok(AnyCoco::Dataset(d)) => Ok(d),
        Ok(AnyCoco::Results(r)) => from_results(r),
        Err(_) => Ok(serde_json::from_str::<CocoFile>(text).context("a COCO dataset")?),
    }
}

pub fn read_coco(path: impl AsRef<Path>) -> anyhow::Result<CocoFile> {
    let path = path.as_ref();
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    parse_coco(&text).with_context(|| format!("parsing COCO JSON {}", path.display()))
}

/// Category names from the CLI: `1=Car,2=Pedestrian`, or the path of a COCO
/// dataset file whose `categories` are used.
pub fn parse_categories(arg: &str) -> anyhow::Result<HashMap<u64, String>> {
    let path = Path::new(arg);
    if path.is_file() {
        let coco = read_coco(path)?;
        anyhow::ensure!(!coco.categories.is_empty(), "{} has no categories", path.display());
        return Ok(coco.categories.into_iter().map(|c| (c.id, c.name)).collect());
    }
    arg.split(',')
        .map(|pair| {
            let (id, name) = pair.split_once('=').with_context(|| format!("{pair:?}: expected <id>=<name>"))?;
            let id = id.trim().parse().with_context(|| format!("{pair:?}: the category id is not a number"))?;
            anyhow::ensure!(!name.trim().is_empty(), "{pair:?}: empty name");
            Ok((id, name.trim().to_string()))
        })
        .collect()
}

impl CocoFile {
    /// Gives categories their names (a results list has none): renames the
    /// ids present and adds the others.
    pub fn name_categories(&mut self, names: &HashMap<u64, String>) {
        for c in &mut self.categories {
            if let Some(n) = names.get(&c.id) {
                c.name.clone_from(n);
            }
        }
        for (&id, name) in names {
            if !self.categories.iter().any(|c| c.id == id) {
                self.categories.push(CocoCategory { id, name: name.clone() });
            }
        }
    }
}

pub fn write_coco(path: impl AsRef<Path>, coco: &CocoFile) -> anyhow::Result<()> {
    let path = path.as_ref();
    let text = serde_json::to_string(coco).context("encoding COCO JSON")?;
    std::fs::write(path, text).with_context(|| format!("writing {}", path.display()))
}

/// The file name without folders and extension: `training/image_2/000001.png` -> `000001`.
fn stem(file_name: &str) -> &str {
    let base = file_name.rsplit(['/', '\\']).next().unwrap_or(file_name);
    base.rsplit_once('.').map_or(base, |(s, _)| s)
}

/// The decoded instances of the image whose file name stem is `frame_id`
/// (`000001` matches `000001.png` and `training/image_2/000001.png`).
/// Instance id = annotation id, class = category name, score = the
/// annotation's score or 1.0 (ground truth has none). Errors: no or several
/// matching images (field `frame_id`), an unknown category, a repeated
/// annotation id, a mask that does not decode (`annotations[i].segmentation...`).
pub fn instances_for_image(coco: &CocoFile, frame_id: &str) -> Result<Vec<Instance>> {
    instances_for_frame(coco, frame_id, 0, 0)
}

/// [`instances_for_image`] for a frame of `image_w` x `image_h`: the size of
/// images that have none (a results list's, matched by `image_id` = the
/// frame number). A results list without an entry for the frame gives no
/// instances (the detector found nothing there).
pub fn instances_for_frame(coco: &CocoFile, frame_id: &str, image_w: u32, image_h: u32) -> Result<Vec<Instance>> {
    let number = frame_id.parse::<u64>().ok();
    let results = !coco.images.is_empty() && coco.images.iter().all(|im| im.file_name.is_empty());
    if results && !coco.images.iter().any(|im| Some(im.id) == number) {
        return match number {
            Some(_) => Ok(Vec::new()),
            None => Err(Error::invalid(
                "frame_id",
                format!("{frame_id:?} is not a number: a COCO results list has image ids"),
            )),
        };
    }
    let matches = |im: &CocoImage| {
        if im.file_name.is_empty() {
            Some(im.id) == number
        } else {
            stem(&im.file_name) == frame_id
        }
    };
    let mut matching = coco.images.iter().filter(|im| matches(im));
    let image = matching.next().ok_or_else(|| {
        Error::invalid("frame_id", format!("no image with file name stem {frame_id:?} in the COCO file"))
    })?;
    if let Some(other) = matching.next() {
        return Err(Error::invalid(
            "frame_id",
            format!("several images match {frame_id:?}: {:?} and {:?}", image.file_name, other.file_name),
        ));
    }
    let names: HashMap<u64, &str> = coco.categories.iter().map(|c| (c.id, c.name.as_str())).collect();
    let mut seen = HashSet::new();
    let mut out = Vec::new();
    for (i, a) in coco.annotations.iter().enumerate().filter(|(_, a)| a.image_id == image.id) {
        let at = format!("annotations[{i}]");
        let class_name = names
            .get(&a.category_id)
            .ok_or_else(|| Error::invalid(format!("{at}.category_id"), format!("no category {}", a.category_id)))?;
        if !seen.insert(a.id) {
            return Err(Error::invalid(format!("{at}.id"), format!("annotation id {} repeats in the image", a.id)));
        }
        let (w, h) =
            if image.width == 0 || image.height == 0 { (image_w, image_h) } else { (image.width, image.height) };
        let mask = a.segmentation.decode(w, h).map_err(|e| e.at("segmentation").at(&at))?;
        out.push(Instance { id: a.id, class_name: class_name.to_string(), score: a.score.unwrap_or(1.0) as f32, mask });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const JSON: &str = r#"{
      "images": [{"id": 7, "file_name": "training/image_2/000001.png", "width": 4, "height": 3},
                 {"id": 8, "file_name": "000002.png", "width": 9, "height": 7}],
      "categories": [{"id": 1, "name": "Car"}, {"id": 2, "name": "Cyclist"}],
      "annotations": [
        {"id": 11, "image_id": 7, "category_id": 1, "segmentation": {"size": [3, 4], "counts": "11133M"}, "score": 0.9},
        {"id": 12, "image_id": 7, "category_id": 2, "segmentation": {"size": [3, 4], "counts": [0, 3, 9]},
         "iscrowd": 1, "area": 3.0, "bbox": [0, 0, 1, 3]},
        {"id": 13, "image_id": 7, "category_id": 1, "segmentation": [[0, 0, 2, 0, 2, 2, 0, 2]],
         "clean_segmentation": [[0, 0, 1, 0, 1, 1]]},
        {"id": 14, "image_id": 8, "category_id": 1, "segmentation": {"size": [7, 9], "counts": "6114100L10O0O0001010O400OL5"}}
      ]
    }"#;

    fn parsed() -> CocoFile {
        serde_json::from_str(JSON).unwrap()
    }

    /// The `coco_json` fuzz target's findings (fuzz/regressions/coco_json/):
    /// a 65536 x 65536 image whose mask is one run of 2^32 - 1 pixels (three
    /// counts), or one triangle over it, made the loader allocate a 4 GiB
    /// crop and spend seconds filling it; now refused by the mask box limit,
    /// unallocated.
    #[test]
    fn a_huge_mask_box_in_a_file_is_refused_before_allocation() {
        for name in ["huge-image-rle.json", "huge-image-polygon.json"] {
            let path = format!("{}/../../fuzz/regressions/coco_json/{name}", env!("CARGO_MANIFEST_DIR"));
            let coco = parse_coco(&std::fs::read_to_string(path).unwrap()).unwrap();
            let e = instances_for_image(&coco, "a").unwrap_err();
            assert!(e.field.starts_with("annotations[0].segmentation"), "{name}: {e}");
            assert!(e.message.contains("65536x65536") && e.message.contains("max_mask_box_pixels"), "{name}: {e}");
        }
    }

    #[test]
    fn parses_all_segmentation_forms() {
        let c = parsed();
        assert!(matches!(
            &c.annotations[0].segmentation,
            Segmentation::Rle(CocoRle { counts: CocoCounts::Compressed(_), .. })
        ));
        assert!(matches!(
            &c.annotations[1].segmentation,
            Segmentation::Rle(CocoRle { counts: CocoCounts::Uncompressed(_), .. })
        ));
        assert!(matches!(&c.annotations[2].segmentation, Segmentation::Polygons(p) if p.len() == 1));
        assert!(c.annotations[2].clean_segmentation.is_some());
        assert_eq!(c.annotations[1].iscrowd, Some(1));
    }

    #[test]
    fn instances_for_the_frame() {
        let c = parsed();
        let inst = instances_for_image(&c, "000001").unwrap();
        assert_eq!(inst.iter().map(|i| i.id).collect::<Vec<_>>(), [11, 12, 13]);
        assert_eq!(inst[0].class_name, "Car");
        assert_eq!((inst[0].score, inst[1].score), (0.9, 1.0));
        assert_eq!(inst[0].mask.pixel_count(), 6);
        assert_eq!(inst[1].mask.pixels().collect::<Vec<_>>(), [(0, 0), (0, 1), (0, 2)]);
        assert_eq!(inst[2].mask.pixel_count(), 4);
        assert_eq!(instances_for_image(&c, "000002").unwrap()[0].mask.pixel_count(), 29);
        assert_eq!(instances_for_image(&c, "000003").unwrap_err().field, "frame_id");
        assert_eq!(stem("a\\b\\000004.jpg"), "000004");
        assert_eq!(stem("000005"), "000005");
    }

    #[test]
    fn bad_annotations_name_the_field() {
        let mut c = parsed();
        if let Segmentation::Rle(r) = &mut c.annotations[1].segmentation {
            r.size = vec![4, 3];
        }
        let e = instances_for_image(&c, "000001").unwrap_err();
        assert_eq!(e.field, "annotations[1].segmentation.size");
        assert!(e.message.contains("mask of the wrong size"));

        let mut c = parsed();
        c.annotations[0].segmentation =
            Segmentation::Rle(CocoRle { size: vec![3, 4], counts: CocoCounts::Compressed("11133".into()) });
        assert_eq!(instances_for_image(&c, "000001").unwrap_err().field, "annotations[0].segmentation.counts");

        let mut c = parsed();
        c.annotations[2].segmentation = Segmentation::Polygons(vec![vec![0.0; 6], vec![0.0, 1.0]]);
        assert_eq!(instances_for_image(&c, "000001").unwrap_err().field, "annotations[2].segmentation[1]");

        let mut c = parsed();
        c.annotations[1].category_id = 5;
        assert_eq!(instances_for_image(&c, "000001").unwrap_err().field, "annotations[1].category_id");

        let mut c = parsed();
        c.annotations[1].id = 11;
        assert_eq!(instances_for_image(&c, "000001").unwrap_err().field, "annotations[1].id");

        let mut c = parsed();
        c.images[1].file_name = "testing/000001.png".into();
        assert!(instances_for_image(&c, "000001").unwrap_err().message.contains("several"));
    }

    /// A results list as detectron2's COCOEvaluator writes it (`coco_instances_results.json`):
    /// RLE with string counts, a polygon entry, image ids as numbers, no annotation ids.
    const RESULTS: &str = r#"[
      {"image_id": 1, "category_id": 3, "bbox": [0, 0, 1, 3], "score": 0.75,
       "segmentation": {"size": [3, 4], "counts": "11133M"}},
      {"image_id": 1, "category_id": 1, "score": 0.5, "segmentation": [[0, 0, 2, 0, 2, 2, 0, 2]]},
      {"image_id": "2", "category_id": 1, "score": 0.9, "segmentation": {"size": [3, 4], "counts": [0, 3, 9]}}
    ]"#;

    #[test]
    fn reads_a_results_list_from_a_file() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("coco_instances_results.json");
        std::fs::write(&p, RESULTS).unwrap();
        let mut c = read_coco(&p).unwrap();
        let inst = instances_for_frame(&c, "000001", 4, 3).unwrap();
        assert_eq!(inst.iter().map(|i| i.id).collect::<Vec<_>>(), [0, 1], "ids = positions in the list");
        assert_eq!((inst[0].class_name.as_str(), inst[0].score), ("category_3", 0.75));
        assert_eq!(inst[0].mask.pixel_count(), 6);
        assert_eq!(inst[1].mask.pixel_count(), 4, "polygons decode against the frame's size");
        assert_eq!(instances_for_frame(&c, "000002", 4, 3).unwrap()[0].id, 2);
        assert!(instances_for_frame(&c, "000009", 4, 3).unwrap().is_empty(), "no detections in that frame");
        assert_eq!(instances_for_frame(&c, "abc", 4, 3).unwrap_err().field, "frame_id");
        // RLE of another size than the frame's is refused with its path.
        assert_eq!(instances_for_frame(&c, "000001", 5, 3).unwrap_err().field, "annotations[0].segmentation.size");

        // Names from --categories, or from a dataset file's categories.
        c.name_categories(&parse_categories("3=Cyclist, 1=Car").unwrap());
        let inst = instances_for_frame(&c, "000001", 4, 3).unwrap();
        assert_eq!((inst[0].class_name.as_str(), inst[1].class_name.as_str()), ("Cyclist", "Car"));
        let dataset = dir.path().join("instances_val.json");
        std::fs::write(&dataset, JSON).unwrap();
        let names = parse_categories(dataset.to_str().unwrap()).unwrap();
        assert_eq!(names[&2], "Cyclist");
        assert!(parse_categories("1:Car").is_err() && parse_categories("x=Car").is_err());

        std::fs::write(&p, r#"[{"image_id": 1, "category_id": 1, "segmentation": {"size": [3, 4]}}]"#).unwrap();
        assert!(format!("{:#}", read_coco(&p).unwrap_err()).contains("results list"));
    }

    #[test]
    fn json_file_round_trip() {
        let mut c = parsed();
        let m = instances_for_image(&c, "000001").unwrap()[2].mask.clone();
        c.annotations[2].clean_segmentation = Some(Segmentation::from_mask(&m, 4, 3));
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("coco.json");
        write_coco(&p, &c).unwrap();
        let back = read_coco(&p).unwrap();
        assert_eq!(back, c);
        let clean = back.annotations[2].clean_segmentation.as_ref().unwrap().decode(4, 3).unwrap();
        assert_eq!(clean, m);
        // Optional fields stay absent rather than becoming nulls.
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(!text.contains("null"), "{text}");
        assert!(read_coco(dir.path().join("missing.json")).is_err());
    }
}
