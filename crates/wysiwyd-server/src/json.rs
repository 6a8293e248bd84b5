//! HTTP JSON: the canonical proto3 JSON mapping of `DensifyRequest` /
//! `DensifyResponse`, generated from the proto by pbjson (in
//! `wysiwyd-proto`), so JSON can never drift from the messages.
//!
//! Read: lowerCamelCase or proto field names (`imageWidth` / `image_width`,
//! even mixed), enums by name (`"METHOD_NEAREST"`) or number, 64-bit
//! integers as numbers or strings, bytes as base64 (standard or URL-safe,
//! padding optional), `"NaN"` / `"Infinity"` for floats; unknown fields are
//! refused with their path, so a typo is never silently ignored. Written:
//! lowerCamelCase, uint64 as strings, enum names, default values omitted.
//! Exactly what protobuf's `json_format` (Python), `JsonFormat` (Java) and
//! `protojson` (Go) read and write.
//!
//! The JSON is converted into the proto message and then takes the shared
//! decode path, so JSON and protobuf clients meet exactly the same rules.
//! Error paths are given back in the client's own spelling: a parse error
//! names the keys as sent, and a decode error's proto path is rewritten by
//! [`error_in_json_terms`] against the body (`imageWidth` for a camelCase
//! body, `image_width` for one with proto names).

use crate::proto;
use serde_json::Value;
use wysiwyd_core::error::{Error, Result};

/// `ErrorInfo.reason` of a body that is not a `DensifyRequest` (see `status`).
pub const MALFORMED_BODY: &str = "MALFORMED_BODY";

/// serde's message for a value that fits none of pbjson's accepted forms
/// (a number or a string holding one): true but unhelpful on its own.
const UNTAGGED: &str = "data did not match any variant of untagged enum";

/// Parses a JSON body into the proto request. Parse errors carry the JSON
/// path of the offending value as the client spelled it
/// (`instances[0].mask.rle.sizes` for an unknown key).
pub fn request_from_json(body: &[u8]) -> Result<proto::DensifyRequest> {
    let mut de = serde_json::Deserializer::from_slice(body);
    let req: proto::DensifyRequest = serde_path_to_error::deserialize(&mut de).map_err(|e| {
        let path = e.path().to_string();
        // serde_path_to_error writes the root as "." (or "?" when the
        // input ends before any value).
        let field = if path == "." || path == "?" { String::new() } else { path };
        let inner = e.inner().to_string();
        let message = if inner.starts_with(UNTAGGED) {
            format!("invalid JSON body: {inner}: expected a number (or a string holding one) in this field's range")
        } else {
            format!("invalid JSON body: {inner}")
        };
        Error::invalid(field, message).with_reason(MALFORMED_BODY)
    })?;
    de.end().map_err(|e| Error::invalid("", format!("invalid JSON body: {e}")).with_reason(MALFORMED_BODY))?;
    Ok(req)
}

/// The canonical JSON of a response.
pub fn response_to_json(r: &proto::DensifyResponse) -> Result<Vec<u8>> {
    serde_json::to_vec(r).map_err(|e| Error::internal(format!("encoding the JSON response: {e}")))
}

/// The canonical JSON body of a request (for clients: `wysiwyd-bench --body json`).
pub fn request_to_json(r: &proto::DensifyRequest) -> Vec<u8> {
    // Serializing a prost message into a Vec cannot fail: every map key is a string.
    serde_json::to_vec(r).unwrap_or_default()
}

/// One step of a dotted field path: `instances[2].mask` is
/// `Name("instances"), Index(2), Name("mask")`.
#[derive(Debug, PartialEq)]
enum Step<'a> {
    Name(&'a str),
    Index(&'a str),
}

fn steps(path: &str) -> Option<Vec<Step<'_>>> {
    let mut out = Vec::new();
    for part in path.split('.') {
        let (name, mut rest) = part.split_at(part.find('[').unwrap_or(part.len()));
        if name.is_empty() {
            return None;
        }
        out.push(Step::Name(name));
        while let Some(r) = rest.strip_prefix('[') {
            let end = r.find(']')?;
            let index = &r[..end];
            if index.is_empty() || !index.bytes().all(|b| b.is_ascii_digit()) {
                return None;
            }
            out.push(Step::Index(index));
            rest = &r[end + 1..];
        }
        if !rest.is_empty() {
            return None;
        }
    }
    Some(out)
}

/// protoc's JSON name of a field: `counts_compressed` -> `countsCompressed`.
fn lower_camel(name: &str) -> String {
    let mut out = String::with_capacity(name.len());
    let mut upper = false;
    for c in name.chars() {
        if c == '_' {
            upper = true;
        } else if upper {
            out.extend(c.to_uppercase());
            upper = false;
        } else {
            out.push(c);
        }
    }
    out
}

/// Whether the body spells its keys as proto field names: some key has an
/// underscore and none has a capital. Decides the spelling of a field the
/// body does not contain (a missing `imageWidth` is reported as such).
fn uses_proto_names(v: &Value) -> bool {
    fn walk(v: &Value, snake: &mut bool, camel: &mut bool) {
        match v {
            Value::Object(o) => {
                for (k, x) in o {
                    *snake |= k.contains('_');
                    *camel |= k.bytes().any(|b| b.is_ascii_uppercase());
                    walk(x, snake, camel);
                }
            }
            Value::Array(a) => a.iter().for_each(|x| walk(x, snake, camel)),
            _ => {}
        }
    }
    let (mut snake, mut camel) = (false, false);
    walk(v, &mut snake, &mut camel);
    snake && !camel
}

/// The key of proto field `name` in `obj` as the client wrote it.
fn key_of(obj: Option<&serde_json::Map<String, Value>>, name: &str, proto_names: bool) -> String {
    let camel = lower_camel(name);
    match obj {
        Some(o) if o.contains_key(name) => name.to_string(),
        Some(o) if o.contains_key(&camel) => camel,
        _ if proto_names => name.to_string(),
        _ => camel,
    }
}

/// Rewrites a decode error's proto field path into the spelling the JSON
/// body used, walking the body along the path. Decode names a wrapper
/// message's one repeated field by the wrapper (`mask.polygons[0]` for
/// `Mask.polygons.polygons[0]`); the JSON path spells the wrapper out. A
/// body that is not JSON (it parsed once, so it is) or a path that is not
/// dotted leaves the error as it is.
pub fn error_in_json_terms(mut err: Error, body: &[u8]) -> Error {
    let Some(steps) = steps(&err.field) else { return err };
    let Ok(root) = serde_json::from_slice::<Value>(body) else { return err };
    let proto_names = uses_proto_names(&root);
    let mut out = String::with_capacity(err.field.len() + 8);
    let mut cur = Some(&root);
    let mut last_name = "";
    for step in steps {
        match step {
            Step::Name(name) => {
                let key = key_of(cur.and_then(Value::as_object), name, proto_names);
                if !out.is_empty() {
                    out.push('.');
                }
                out.push_str(&key);
                cur = cur.and_then(|v| v.get(&key));
                last_name = name;
            }
            Step::Index(i) => {
                if let Some(Value::Object(o)) = cur {
                    let key = key_of(Some(o), last_name, proto_names);
                    out.push('.');
                    out.push_str(&key);
                    cur = o.get(&key);
                }
                out.push('[');
                out.push_str(i);
                out.push(']');
                cur = cur.and_then(|v| v.get(i.parse::<usize>().unwrap_or(usize::MAX)));
            }
        }
    }
    err.field = out;
    err
}

#[cfg(test)]
mod tests {
    use super::*;
    use base64::engine::general_purpose::STANDARD as B64;
    use base64::Engine as _;

    fn parse(s: &str) -> Result<proto::DensifyRequest> {
        request_from_json(s.as_bytes())
    }

    #[test]
    fn reads_both_spellings_and_every_scalar_form() {
        let pts = B64.encode([0u8; 16]);
        let body = format!(
            r#"{{"frameId": "a", "points": "{pts}", "image_width": 4, "imageHeight": "3",
                "calibration": {{"generic": {{"k": [1,0,0,0,1,0,0,0,1], "lidarToCamera": [1,0,0,0,0,1,0,0,0,0,1,0,0,0,0,1]}}}},
                "instances": [
                  {{"id": "1", "mask": {{"rle": {{"size": [3, 4], "countsCompressed": "03"}}}}}},
                  {{"id": 2, "mask": {{"rle": {{"size": [3, 4], "counts": [1, 2, 9]}}}}}},
                  {{"id": 3, "mask": {{"polygons": {{"polygons": [{{"xy": [0, 0, 2, 0, 2, 2]}}]}}}}}},
                  {{"id": 4, "class_name": "Car", "score": "NaN",
                    "mask": {{"bitmap": {{"x": 1, "y": 1, "width": 1, "height": 1, "data": "AQ"}}}}}}],
                "options": {{"method": "METHOD_IPBASIC", "deadline_ms": 20, "returnKept": true}}}}"#
        );
        let r = parse(&body).unwrap();
        assert_eq!((r.frame_id.as_str(), r.points.len(), r.image_width, r.image_height), ("a", 16, 4, 3));
        assert_eq!(r.instances.iter().map(|i| i.id).collect::<Vec<_>>(), [1, 2, 3, 4]);
        let kinds: Vec<_> = r.instances.iter().map(|i| i.mask.clone().and_then(|m| m.kind)).collect();
        assert!(
            matches!(&kinds[0], Some(proto::mask::Kind::Rle(c)) if c.counts_compressed == "03" && c.counts.is_empty())
        );
        assert!(matches!(&kinds[1], Some(proto::mask::Kind::Rle(c)) if c.counts == vec![1, 2, 9]));
        assert!(matches!(&kinds[2], Some(proto::mask::Kind::Polygons(p)) if p.polygons[0].xy.len() == 6));
        assert!(matches!(&kinds[3], Some(proto::mask::Kind::Bitmap(b)) if b.data == vec![1]));
        assert!(r.instances[3].score.is_nan());
        let o = r.options.unwrap();
        assert_eq!((o.method, o.deadline_ms, o.return_kept), (proto::Method::Ipbasic as i32, 20, true));
        assert_eq!(parse(r#"{"options": {"method": 2}}"#).unwrap().options.unwrap().method, 2);
    }

    #[test]
    fn parse_errors_name_the_keys_as_sent() {
        let e = parse(r#"{"frameId": "a", "pionts": ""}"#).unwrap_err();
        assert_eq!((e.field.as_str(), e.reason), ("pionts", MALFORMED_BODY));
        assert!(e.message.contains("unknown field `pionts`"), "{}", e.message);
        let e = parse(r#"{"instances": [{"id": 1}, {"id": 2, "mask": {"rle": {"sizes": [1, 1]}}}]}"#).unwrap_err();
        assert_eq!(e.field, "instances[1].mask.rle.sizes");
        for (body, field) in [
            (r#"{"imageWidth": -3}"#, "imageWidth"),
            (r#"{"image_width": "wide"}"#, "image_width"),
            (r#"{"frame_id": 5}"#, "frame_id"),
            (r#"{"frameId": [1]}"#, "frameId"),
            (r#"{"points": "not base64!"}"#, "points"),
            (r#"{"options": {"method": "nearest"}}"#, "options.method"),
            (r#"{"options": {"method": 9}}"#, "options.method"),
            (
                r#"{"instances": [{"mask": {"rle": {"size": [1, 1], "counts": [1, -2]}}}]}"#,
                "instances[0].mask.rle.counts[1]",
            ),
            (r#"{"instances": [{"mask": {"bitmap": {"data": "%%"}}}]}"#, "instances[0].mask.bitmap.data"),
        ] {
            assert_eq!(parse(body).unwrap_err().field, field, "{body}");
        }
        assert!(parse(r#"{"imageWidth": -3}"#).unwrap_err().message.contains("expected a number"));
        assert!(parse(r#"{"options": {"method": "nearest"}}"#).unwrap_err().message.contains("METHOD_NEAREST"));
        // A oneof given twice, a field given in both spellings.
        assert!(parse(r#"{"instances": [{"mask": {"polygons": {}, "rle": {}}}]}"#).is_err());
        assert!(parse(r#"{"calibration": {"kitti": {}, "generic": {}}}"#).is_err());
        assert!(parse(r#"{"frameId": "a", "frame_id": "b"}"#).is_err());
        assert_eq!(parse("{").unwrap_err().field, "");
        assert_eq!(parse("{} {}").unwrap_err().field, "");
    }

    #[test]
    fn writes_canonical_json_and_reads_it_back() {
        let r = proto::DensifyResponse {
            frame_id: "x".into(),
            instances: vec![proto::InstanceResult {
                id: 5,
                method: proto::Method::Nearest as i32,
                virtual_points: vec![0; 32],
                virtual_count: 2,
                ..Default::default()
            }],
            merged_points: vec![],
            timings: Some(proto::StageTimings { total_us: 99, ..Default::default() }),
            contract: "wysiwyd-v1".into(),
        };
        let bytes = response_to_json(&r).unwrap();
        let v: Value = serde_json::from_slice(&bytes).unwrap();
        assert_eq!(v["frameId"], "x");
        assert_eq!(v["instances"][0]["id"], "5", "uint64 as a string");
        assert_eq!(v["instances"][0]["method"], "METHOD_NEAREST");
        assert_eq!(v["instances"][0]["virtualCount"], 2);
        assert_eq!(B64.decode(v["instances"][0]["virtualPoints"].as_str().unwrap()).unwrap().len(), 32);
        assert!(v.get("mergedPoints").is_none(), "defaults omitted");
        assert_eq!(v["timings"]["totalUs"], "99");
        assert_eq!(serde_json::from_slice::<proto::DensifyResponse>(&bytes).unwrap(), r);
        let req = proto::DensifyRequest { frame_id: "f".into(), image_width: 4, ..Default::default() };
        assert_eq!(parse(std::str::from_utf8(&request_to_json(&req)).unwrap()).unwrap(), req);
    }

    #[test]
    fn error_paths_in_the_spelling_of_the_body() {
        let f = |body: &str, p: &str| error_in_json_terms(Error::invalid(p, "x"), body.as_bytes()).field;
        let camel = r#"{"imageWidth": 0, "instances": [{"mask": {"rle": {"countsCompressed": "}"}}},
                        {"mask": {"polygons": {"polygons": [{"xy": [1, 2]}]}}}]}"#;
        assert_eq!(f(camel, "image_width"), "imageWidth");
        assert_eq!(f(camel, "image_height"), "imageHeight", "absent: the body's style");
        assert_eq!(f(camel, "instances[0].mask.rle.counts_compressed"), "instances[0].mask.rle.countsCompressed");
        assert_eq!(f(camel, "instances[1].mask.polygons[0].xy"), "instances[1].mask.polygons.polygons[0].xy");
        assert_eq!(f(camel, "calibration.kitti.r0_rect"), "calibration.kitti.r0Rect");
        let snake = r#"{"image_width": 0, "instances": [{"mask": {"rle": {"counts_compressed": "}"}}}]}"#;
        assert_eq!(f(snake, "image_width"), "image_width");
        assert_eq!(f(snake, "calibration.kitti.r0_rect"), "calibration.kitti.r0_rect");
        assert_eq!(f(snake, "instances[0].mask.rle.counts_compressed"), "instances[0].mask.rle.counts_compressed");
        // Mixed: each key as sent.
        assert_eq!(f(r#"{"image_width": 1, "frameId": "a"}"#, "image_width"), "image_width");
        assert_eq!(f(r#"{"points": ""}"#, "points[3]"), "points[3]");
        assert_eq!(f("{}", ""), "");
    }

    #[test]
    fn path_steps() {
        assert_eq!(
            steps("instances[2].mask.rle.counts[10]").unwrap(),
            [
                Step::Name("instances"),
                Step::Index("2"),
                Step::Name("mask"),
                Step::Name("rle"),
                Step::Name("counts"),
                Step::Index("10")
            ]
        );
        for bad in ["", "[1]", "a[", "a[x]", "a[1]b", "a..b"] {
            assert!(steps(bad).is_none(), "{bad}");
        }
    }
}
