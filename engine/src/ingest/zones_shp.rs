//! TLC taxi zones as the TLC distributes them: the shapefile `taxi_zones.shp` with its
//! `.shx` index, `.dbf` attributes and `.prj` coordinate system (NY State Plane feet,
//! EPSG:2263), loose or inside `taxi_zones.zip`.
//!
//! The `.prj` is read ([`super::crs`]) and the polygons reprojected to lon/lat, so the
//! zones are the GeoJSON's: same `LocationID` / `zone` / `borough` attributes, the same
//! relabelling of the mislabelled polygons ([`super::zones`]). Shapefile rings are
//! grouped into polygons by ESRI's convention (outer rings clockwise, holes
//! counter-clockwise), each hole given to the outer ring that contains it.
//!
//! Every missing part, unsupported coordinate system or non-polygon file is an error
//! naming the file; nothing is guessed.

use super::crs::{SUPPORTED, ZoneCrs};
use super::zones::{RawZone, TaxiZones, ring_contains};
use crate::error::{EngineError, Result};
use shapefile::dbase::{self, FieldValue};
use shapefile::{PolygonRing, Shape, ShapeReader, ShapeType};
use std::io::{Cursor, Read};
use std::path::{Path, PathBuf};

/// What a zones file is, by its first bytes (then its extension).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum ZoneFormat {
    /// An ESRI shapefile's `.shp`.
    Shapefile,
    /// A zip archive (holding a shapefile).
    Zip,
    /// Anything else is read as GeoJSON.
    GeoJson,
}

/// The largest member of a zones archive read (the TLC's whole zip is about 1 MB): an
/// archive claiming more is refused rather than inflated.
const MAX_MEMBER_BYTES: u64 = 1 << 30;

/// Tells a zones file's format by its magic number, then its extension.
pub(crate) fn format_of(path: &Path) -> Result<ZoneFormat> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    if matches!(ext.as_str(), "shx" | "dbf" | "prj" | "cpg") {
        return Err(EngineError::Input {
            path: path.to_path_buf(),
            message: format!(
                "a shapefile's .{ext} alone is not a zones file: give the .shp (with its \
                 .shx, .dbf and .prj beside it) or the TLC's taxi_zones.zip"
            ),
        });
    }
    let mut head = [0u8; 4];
    let n = std::fs::File::open(path)
        .and_then(|mut f| f.read(&mut head))
        .map_err(|e| EngineError::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
    Ok(match (&head[..n], ext.as_str()) {
        // File code 9994, big-endian.
        ([0, 0, 0x27, 0x0a], _) | (_, "shp") => ZoneFormat::Shapefile,
        ([b'P', b'K', ..], _) | (_, "zip") => ZoneFormat::Zip,
        _ => ZoneFormat::GeoJson,
    })
}

/// The four files of a shapefile, read.
struct Parts {
    shp: Vec<u8>,
    shx: Vec<u8>,
    dbf: Vec<u8>,
    prj: String,
}

/// What each part is for, in "missing" errors.
fn role(ext: &str) -> &'static str {
    match ext {
        "shx" => "the index of the shapes",
        "dbf" => "the zones' LocationID, zone and borough",
        "prj" => "the coordinate system",
        _ => "the shapes",
    }
}

/// A sibling of `shp` with extension `ext` (or its upper-case form).
fn sibling(shp: &Path, ext: &str) -> Option<PathBuf> {
    [ext.to_string(), ext.to_ascii_uppercase()]
        .into_iter()
        .map(|e| shp.with_extension(e))
        .find(|p| p.is_file())
}

/// The files a zones input consists of, for the scenario's input checksums: a `.shp`
/// with its `.shx`, `.dbf` and `.prj`, else the file alone.
pub fn zone_files(path: &Path) -> Vec<PathBuf> {
    let mut v = vec![path.to_path_buf()];
    if matches!(format_of(path), Ok(ZoneFormat::Shapefile)) {
        v.extend(
            ["shx", "dbf", "prj"]
                .iter()
                .filter_map(|e| sibling(path, e)),
        );
    }
    v
}

/// Reads a loose shapefile: `path` is the `.shp`, the other three beside it.
pub(crate) fn read_shapefile(path: &Path) -> Result<TaxiZones> {
    let read = |p: &Path| {
        std::fs::read(p).map_err(|e| EngineError::Io {
            path: p.to_path_buf(),
            source: e,
        })
    };
    let part = |ext: &str| -> Result<Vec<u8>> {
        let p = sibling(path, ext).ok_or_else(|| EngineError::Input {
            path: path.with_extension(ext),
            message: format!(
                "missing: a shapefile needs its .{ext} ({}) beside the .shp; the TLC's \
                 taxi_zones.zip holds all of them",
                role(ext)
            ),
        })?;
        read(&p)
    };
    let parts = Parts {
        shp: read(path)?,
        shx: part("shx")?,
        dbf: part("dbf")?,
        prj: String::from_utf8_lossy(&part("prj")?).into_owned(),
    };
    let blame = |ext: &str, message: String| EngineError::Input {
        path: sibling(path, ext).unwrap_or_else(|| path.with_extension(ext)),
        message,
    };
    from_parts(path, parts, &blame)
}

/// Reads the shapefile inside a zip archive (the TLC's `taxi_zones.zip`).
pub(crate) fn read_zip(path: &Path) -> Result<TaxiZones> {
    let err = |message: String| EngineError::Input {
        path: path.to_path_buf(),
        message,
    };
    let file = std::fs::File::open(path).map_err(|e| EngineError::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file))
        .map_err(|e| err(format!("not a readable zip archive: {e}")))?;
    let names: Vec<String> = zip
        .file_names()
        .filter_map(|n| n.ok().map(|n| n.to_string()))
        .collect();
    // macOS adds `__MACOSX/._x.shp` resource forks: not shapefiles.
    let shps: Vec<&String> = names
        .iter()
        .filter(|n| n.to_ascii_lowercase().ends_with(".shp"))
        .filter(|n| {
            !n.starts_with("__MACOSX/")
                && !n.rsplit('/').next().is_some_and(|b| b.starts_with("._"))
        })
        .collect();
    let shp = match shps.as_slice() {
        [one] => (*one).clone(),
        [] => {
            let mut listed: Vec<&str> = names.iter().take(10).map(String::as_str).collect();
            if names.len() > 10 {
                listed.push("...");
            }
            return Err(err(format!(
                "the archive holds no .shp shapefile (it has: {}); give the TLC's \
                 taxi_zones.zip, a .shp or a GeoJSON",
                if listed.is_empty() {
                    "nothing".to_string()
                } else {
                    listed.join(", ")
                }
            )));
        }
        many => {
            let listed: Vec<&str> = many.iter().map(|s| s.as_str()).collect();
            return Err(err(format!(
                "the archive holds {} shapefiles ({}): extract the zones' one and give its .shp",
                many.len(),
                listed.join(", ")
            )));
        }
    };
    let stem = &shp[..shp.len() - 4];
    let member = |ext: &str| -> Option<String> {
        names
            .iter()
            .find(|n| {
                n.len() == stem.len() + 1 + ext.len()
                    && n.starts_with(stem)
                    && n[stem.len()..].eq_ignore_ascii_case(&format!(".{ext}"))
            })
            .cloned()
    };
    let mut read = |name: &str| -> Result<Vec<u8>> {
        let mut f = zip
            .by_name(name)
            .map_err(|e| err(format!("{name}: cannot read it from the archive: {e}")))?;
        if f.size() > MAX_MEMBER_BYTES {
            return Err(err(format!(
                "{name}: {} bytes uncompressed, more than the {} a zones file can need",
                f.size(),
                MAX_MEMBER_BYTES
            )));
        }
        let mut v = Vec::with_capacity(f.size() as usize);
        f.by_ref()
            .take(MAX_MEMBER_BYTES)
            .read_to_end(&mut v)
            .map_err(|e| err(format!("{name}: cannot read it from the archive: {e}")))?;
        Ok(v)
    };
    let mut part = |ext: &str| -> Result<Vec<u8>> {
        let name = member(ext).ok_or_else(|| {
            err(format!(
                "{stem}.{ext} missing from the archive: a shapefile needs its .{ext} ({}) \
                 beside {shp}",
                role(ext)
            ))
        })?;
        read(&name)
    };
    let parts = Parts {
        shx: part("shx")?,
        dbf: part("dbf")?,
        prj: String::from_utf8_lossy(&part("prj")?).into_owned(),
        shp: part("shp")?,
    };
    let blame = |ext: &str, message: String| err(format!("{stem}.{ext}: {message}"));
    from_parts(path, parts, &blame)
}

/// A ring's points, and whether it is an outer ring (else a hole).
type Ring = (bool, Vec<(f64, f64)>);

/// A numeric attribute (dBase stores them in several field types).
fn number(v: Option<&FieldValue>) -> Option<f64> {
    match v? {
        FieldValue::Numeric(x) => *x,
        FieldValue::Float(x) => x.map(f64::from),
        FieldValue::Integer(i) => Some(f64::from(*i)),
        FieldValue::Double(x) | FieldValue::Currency(x) => Some(*x),
        _ => None,
    }
}

fn text(v: Option<&FieldValue>) -> String {
    match v {
        Some(FieldValue::Character(Some(s))) | Some(FieldValue::Memo(s)) => s.trim().to_string(),
        _ => String::new(),
    }
}

/// Polygons from shapefile rings (`true` = outer): each hole goes to the outer ring that
/// contains its first vertex, else to the last outer ring before it. A file with holes
/// only (rings all wound the wrong way) has its rings taken as outer rings.
fn group_rings(rings: Vec<Ring>) -> Vec<Vec<Vec<(f64, f64)>>> {
    if !rings.iter().any(|r| r.0) {
        return rings.into_iter().map(|(_, r)| vec![r]).collect();
    }
    let mut polys: Vec<Vec<Vec<(f64, f64)>>> = Vec::new();
    let mut holes = Vec::new();
    for (outer, ring) in rings {
        if outer {
            polys.push(vec![ring]);
        } else {
            holes.push((polys.len().saturating_sub(1), ring));
        }
    }
    for (last, hole) in holes {
        let at = hole
            .first()
            .and_then(|&(x, y)| polys.iter().position(|p| ring_contains(&p[0], x, y)));
        polys[at.unwrap_or(last)].push(hole);
    }
    polys
}

/// The rings of one shape, 2-D, `true` for outer rings; an error for non-polygons.
fn rings_of(shape: Shape) -> std::result::Result<Vec<Ring>, String> {
    fn conv<P>(rings: Vec<PolygonRing<P>>, xy: impl Fn(&P) -> (f64, f64)) -> Vec<Ring> {
        rings
            .into_iter()
            .map(|r| {
                let outer = matches!(r, PolygonRing::Outer(_));
                (outer, r.into_inner().iter().map(&xy).collect())
            })
            .collect()
    }
    match shape {
        Shape::Polygon(p) => Ok(conv(p.into_inner(), |q| (q.x, q.y))),
        Shape::PolygonM(p) => Ok(conv(p.into_inner(), |q| (q.x, q.y))),
        Shape::PolygonZ(p) => Ok(conv(p.into_inner(), |q| (q.x, q.y))),
        Shape::NullShape => Err("a null shape (no geometry)".into()),
        other => Err(format!("a {} shape, not a polygon", other.shapetype())),
    }
}

/// Checks a `.shp` or `.shx` header: the file code, and the length it gives against the
/// file's (a truncated download is the usual cause of a mismatch).
fn check_header(bytes: &[u8]) -> std::result::Result<(), String> {
    if bytes.len() < 100 || bytes[..4] != [0, 0, 0x27, 0x0a] {
        return Err(format!(
            "not a shapefile part ({} bytes, without the 100-byte header of file code 9994)",
            bytes.len()
        ));
    }
    // Big-endian, in 16-bit words.
    let words = u32::from_be_bytes([bytes[24], bytes[25], bytes[26], bytes[27]]);
    let said = u64::from(words) * 2;
    if said != bytes.len() as u64 {
        return Err(format!(
            "its header gives {said} bytes but the file has {}: truncated or corrupt",
            bytes.len()
        ));
    }
    Ok(())
}

/// Builds the zones from a shapefile's parts. `blame(ext, message)` makes an error
/// naming the part; `path` is what the user gave.
fn from_parts(
    path: &Path,
    parts: Parts,
    blame: &dyn Fn(&str, String) -> EngineError,
) -> Result<TaxiZones> {
    let crs = ZoneCrs::from_prj(&parts.prj).map_err(|e| {
        blame(
            "prj",
            format!(
                "{e}. movi reads {SUPPORTED}; reproject the file (e.g. `ogr2ogr -t_srs \
                 EPSG:4326 zones.geojson taxi_zones.shp`) or give the TLC's GeoJSON"
            ),
        )
    })?;
    let reproject = crs.to_lonlat().map_err(|e| blame("prj", e))?;
    for (ext, bytes) in [("shp", &parts.shp), ("shx", &parts.shx)] {
        check_header(bytes).map_err(|e| blame(ext, e))?;
    }
    let shapes =
        ShapeReader::with_shx(Cursor::new(parts.shp), Cursor::new(parts.shx)).map_err(|e| {
            blame(
                "shp",
                format!("not a readable shapefile with its .shx: {e}"),
            )
        })?;
    let kind = shapes.header().shape_type;
    if !matches!(
        kind,
        ShapeType::Polygon | ShapeType::PolygonM | ShapeType::PolygonZ
    ) {
        return Err(blame(
            "shp",
            format!("holds {kind} shapes; taxi zones are polygons (Polygon, PolygonM or PolygonZ)"),
        ));
    }
    let count = shapes
        .shape_count()
        .map_err(|e| blame("shx", format!("unreadable index: {e}")))?;
    let dbf = dbase::Reader::new(Cursor::new(parts.dbf))
        .map_err(|e| blame("dbf", format!("not a readable dBase file: {e}")))?;
    let records = dbf.header().num_records as usize;
    if records != count {
        return Err(blame(
            "dbf",
            format!(
                "{records} attribute records for {count} shapes: the .dbf belongs to another .shp"
            ),
        ));
    }
    let mut reader = shapefile::Reader::new(shapes, dbf);
    let mut raw = Vec::with_capacity(count);
    for (i, item) in reader.iter_shapes_and_records().enumerate() {
        let (shape, record) = item.map_err(|e| match e {
            shapefile::Error::DbaseError(e) => blame(
                "dbf",
                format!("record {i} is unreadable (truncated or corrupt?): {e}"),
            ),
            e => blame(
                "shp",
                format!("record {i} is unreadable (truncated or corrupt?): {e}"),
            ),
        })?;
        // dBase field names are case-insensitive; the TLC writes `LocationID`.
        let fields: Vec<(String, FieldValue)> = record.into_iter().collect();
        let field = |k: &str| {
            fields
                .iter()
                .find(|(n, _)| n.trim().eq_ignore_ascii_case(k))
                .map(|(_, v)| v)
        };
        let id = |k: &str| {
            number(field(k)).filter(|x| x.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(x))
        };
        let loc = id("LocationID").ok_or_else(|| {
            blame(
                "dbf",
                format!("record {i}: missing numeric `LocationID` (a whole number)"),
            )
        })? as u32;
        let obj = id("OBJECTID").map(|x| x as u32);
        let rings =
            rings_of(shape).map_err(|e| blame("shp", format!("record {i} (zone {loc}) is {e}")))?;
        let mut lonlat = Vec::with_capacity(rings.len());
        for (outer, mut ring) in rings {
            reproject
                .apply(&mut ring)
                .map_err(|e| blame("shp", format!("record {i} (zone {loc}): {e}")))?;
            lonlat.push((outer, ring));
        }
        raw.push(RawZone {
            location_id: loc,
            object_id: obj,
            name: text(field("zone")),
            borough: text(field("borough")),
            polygons: group_rings(lonlat),
        });
    }
    if raw.len() != count {
        return Err(blame(
            "shp",
            format!("{} of {count} shapes read", raw.len()),
        ));
    }
    TaxiZones::from_raw(path, raw)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(x0: f64, y0: f64, s: f64) -> Vec<(f64, f64)> {
        vec![
            (x0, y0),
            (x0, y0 + s),
            (x0 + s, y0 + s),
            (x0 + s, y0),
            (x0, y0),
        ]
    }

    #[test]
    fn holes_go_to_the_outer_ring_that_contains_them() {
        let polys = group_rings(vec![
            (true, square(0.0, 0.0, 10.0)),
            (true, square(20.0, 0.0, 10.0)),
            // A hole of the first polygon listed after the second.
            (false, square(4.0, 4.0, 2.0)),
        ]);
        assert_eq!(polys.len(), 2);
        assert_eq!(polys[0].len(), 2);
        assert_eq!(polys[1].len(), 1);
        // Rings all wound as holes: taken as outer rings.
        let polys = group_rings(vec![
            (false, square(0.0, 0.0, 1.0)),
            (false, square(5.0, 5.0, 1.0)),
        ]);
        assert_eq!(polys.len(), 2);
    }
}
