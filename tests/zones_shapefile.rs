//! The TLC taxi zones as the TLC distributes them: a shapefile in NY State Plane feet
//! (EPSG:2263), loose or in its `.zip`, give the same zones as the GeoJSON; broken or
//! foreign shapefiles are errors naming the file.
//!
//! The shared data has only the GeoJSON, so each test writes the shapefile itself: the
//! GeoJSON's polygons projected forward into EPSG:2263 (proj4rs, the crate the reader
//! uses the other way), with the shapefile crate's writer, and the TLC's own `.prj` text.

mod common;
mod robustness_common;

use common::{data, temp_dir};
use movi_engine::geo::LonLatBox;
use movi_engine::ingest::zones::{TaxiZones, ZoneGrid};
use movi_engine::prepared::{CellSpec, PAPER_CELL_DEG, grid_of};
use proj4rs::proj::Proj;
use robustness_common::*;
use shapefile::dbase::{FieldName, FieldValue, Record, TableWriterBuilder};
use shapefile::{Point, Polygon, PolygonRing};
use std::io::Write;
use std::path::{Path, PathBuf};

/// The TLC's `taxi_zones.prj`, as in its `taxi_zones.zip` (ESRI WKT 1).
const TLC_PRJ: &str = r#"PROJCS["NAD_1983_StatePlane_New_York_Long_Island_FIPS_3104_Feet",GEOGCS["GCS_North_American_1983",DATUM["D_North_American_1983",SPHEROID["GRS_1980",6378137.0,298.257222101]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]],PROJECTION["Lambert_Conformal_Conic"],PARAMETER["False_Easting",984250.0],PARAMETER["False_Northing",0.0],PARAMETER["Central_Meridian",-74.0],PARAMETER["Standard_Parallel_1",40.66666666666666],PARAMETER["Standard_Parallel_2",41.03333333333333],PARAMETER["Latitude_Of_Origin",40.16666666666666],UNIT["Foot_US",0.3048006096012192]]"#;

/// EPSG:2263 as the EPSG dataset defines it (PROJ string), written out here rather than
/// taken from the engine so that the test does not check the reader against itself.
const EPSG_2263: &str = "+proj=lcc +lat_1=41.03333333333333 +lat_2=40.66666666666666 \
     +lat_0=40.16666666666666 +lon_0=-74 +x_0=300000.0000000001 +y_0=0 +ellps=GRS80 \
     +towgs84=0,0,0 +units=us-ft +no_defs";

fn to_2263(points: &mut [(f64, f64)]) {
    let from =
        Proj::from_proj_string("+proj=longlat +ellps=GRS80 +towgs84=0,0,0 +no_defs").unwrap();
    let to = Proj::from_proj_string(EPSG_2263).unwrap();
    for p in points.iter_mut() {
        let mut q = (p.0.to_radians(), p.1.to_radians());
        proj4rs::transform::transform(&from, &to, &mut q).unwrap();
        *p = q;
    }
}

fn ring(v: &serde_json::Value) -> Vec<(f64, f64)> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|p| (p[0].as_f64().unwrap(), p[1].as_f64().unwrap()))
        .collect()
}

/// Writes `DIR/taxi_zones.{shp,shx,dbf,prj}` from the shared GeoJSON, in EPSG:2263.
fn write_tlc_shapefile(dir: &Path) -> PathBuf {
    let doc: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(data().join("zones/taxi_zones.geojson")).unwrap(),
    )
    .unwrap();
    let name = |n: &str| FieldName::try_from(n).unwrap();
    let table = TableWriterBuilder::new()
        .add_numeric_field(name("OBJECTID"), 9, 0)
        .add_numeric_field(name("Shape_Leng"), 19, 11)
        .add_numeric_field(name("Shape_Area"), 19, 11)
        .add_character_field(name("zone"), 254)
        .add_numeric_field(name("LocationID"), 4, 0)
        .add_character_field(name("borough"), 254);
    let shp = dir.join("taxi_zones.shp");
    let mut w = shapefile::Writer::from_path(&shp, table).unwrap();
    for f in doc["features"].as_array().unwrap() {
        let g = &f["geometry"];
        let polys: Vec<&serde_json::Value> = match g["type"].as_str().unwrap() {
            "Polygon" => vec![&g["coordinates"]],
            _ => g["coordinates"].as_array().unwrap().iter().collect(),
        };
        let mut rings = Vec::new();
        for p in polys {
            for (k, r) in p.as_array().unwrap().iter().enumerate() {
                let mut pts = ring(r);
                to_2263(&mut pts);
                let pts: Vec<Point> = pts.into_iter().map(|(x, y)| Point::new(x, y)).collect();
                // The writer winds outer rings clockwise and holes counter-clockwise.
                rings.push(if k == 0 {
                    PolygonRing::Outer(pts)
                } else {
                    PolygonRing::Inner(pts)
                });
            }
        }
        let p = &f["properties"];
        let mut rec = Record::default();
        let num = |k: &str| FieldValue::Numeric(p[k].as_f64());
        let chr = |k: &str| FieldValue::Character(p[k].as_str().map(str::to_string));
        for k in ["OBJECTID", "Shape_Leng", "Shape_Area", "LocationID"] {
            rec.insert(k.to_string(), num(k));
        }
        for k in ["zone", "borough"] {
            rec.insert(k.to_string(), chr(k));
        }
        w.write_shape_and_record(&Polygon::with_rings(rings), &rec)
            .unwrap();
    }
    drop(w);
    std::fs::write(dir.join("taxi_zones.prj"), TLC_PRJ).unwrap();
    shp
}

/// A zip of `files` (name in the archive, path).
fn zip_of(out: &Path, files: &[(&str, PathBuf)]) -> PathBuf {
    let mut z = zip::ZipWriter::new(std::fs::File::create(out).unwrap());
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    for (name, path) in files {
        z.start_file(*name, opts).unwrap();
        z.write_all(&std::fs::read(path).unwrap()).unwrap();
    }
    z.finish().unwrap();
    out.to_path_buf()
}

fn parts(dir: &Path, prefix: &str, exts: &[&str]) -> Vec<(String, PathBuf)> {
    exts.iter()
        .map(|e| {
            (
                format!("{prefix}taxi_zones.{e}"),
                dir.join(format!("taxi_zones.{e}")),
            )
        })
        .collect()
}

fn zip_parts(out: &Path, files: &[(String, PathBuf)]) -> PathBuf {
    let v: Vec<(&str, PathBuf)> = files.iter().map(|(n, p)| (n.as_str(), p.clone())).collect();
    zip_of(out, &v)
}

#[test]
fn the_tlc_shapefile_and_its_zip_give_the_geojsons_cell_zone_table() {
    let dir = temp_dir("zones_shp_same");
    let shp = write_tlc_shapefile(&dir);
    // The TLC's zip holds the four files at its root; a folder inside works too.
    let zipped = zip_parts(
        &dir.join("taxi_zones.zip"),
        &parts(&dir, "taxi_zones/", &["shp", "shx", "dbf", "prj"]),
    );
    let geo = TaxiZones::read(&data().join("zones/taxi_zones.geojson")).unwrap();
    let (projection, grid) = grid_of(&LonLatBox::PAPER, CellSpec::Degrees(PAPER_CELL_DEG));
    let want = ZoneGrid::assign(&geo, &grid, &projection);
    for path in [&shp, &zipped] {
        let z = TaxiZones::read(path).unwrap();
        assert_eq!(z.ids(), geo.ids(), "{}", path.display());
        assert_eq!(z.relabelled, geo.relabelled, "{}", path.display());
        for (a, b) in z.zones().iter().zip(geo.zones()) {
            assert_eq!((a.id, &a.name, &a.borough), (b.id, &b.name, &b.borough));
            // Reprojected there and back: the vertices agree to well under a millimetre.
            assert_eq!(
                a.polygons
                    .iter()
                    .flatten()
                    .map(Vec::len)
                    .collect::<Vec<_>>(),
                b.polygons
                    .iter()
                    .flatten()
                    .map(Vec::len)
                    .collect::<Vec<_>>(),
                "zone {}: the same rings",
                a.id
            );
            for (&(x, y), &(u, v)) in a
                .polygons
                .iter()
                .flatten()
                .flatten()
                .zip(b.polygons.iter().flatten().flatten())
            {
                assert!(
                    (x - u).abs() < 1e-8 && (y - v).abs() < 1e-8,
                    "zone {}",
                    a.id
                );
            }
        }
        let got = ZoneGrid::assign(&z, &grid, &projection);
        // Every cell equal: a vertex moves by less than 1e-8 degrees (1 mm) through the
        // round trip, and no cell centre of the paper grid lies that close to a boundary.
        let differ = (0..grid.len())
            .filter(|&c| got.cell_zone[c] != want.cell_zone[c])
            .count();
        assert_eq!(differ, 0, "{} of {} cells differ", differ, grid.len());
        assert_eq!(got, want);
        // The README's 232 zones in the paper's area.
        assert_eq!(got.zones_in_area.len(), 232);
    }
}

#[test]
fn state_plane_coordinates_reproject_to_the_right_place() {
    let dir = temp_dir("zones_shp_point");
    // One square zone around each reference point, in EPSG:2263 feet, read back as lon/lat
    // (NAD83, which movi takes as WGS84) and compared, in metres:
    //  - (984 250 ftUS, 0): EPSG:2263's false origin, by the EPSG definition of the
    //    system exactly 40°10'N 74°W;
    //  - the Empire State Building, JFK airport and Montauk Point: NAD83 lon/lat and
    //    their EPSG:2263 coordinates from PROJ 9.5.1 (pyproj 3.7.2,
    //    `Transformer.from_crs(4269, 2263, always_xy=True)`: a pure projection, no datum
    //    shift), the reference implementation proj4rs follows. Montauk, 130 km east of
    //    the central meridian, exercises the cone away from it.
    let refs: [((f64, f64), (f64, f64)); 4] = [
        ((984_250.0, 0.0), (-74.0, 40.0 + 10.0 / 60.0)),
        ((988287.5775, 212091.2175), (-73.985428, 40.748817)),
        ((1045832.7247, 172997.2603), (-73.7781, 40.6413)),
        ((1575125.4860, 336667.7553), (-71.8569, 41.0709)),
    ];
    let table = TableWriterBuilder::new()
        .add_numeric_field(FieldName::try_from("LocationID").unwrap(), 4, 0)
        .add_character_field(FieldName::try_from("zone").unwrap(), 20)
        .add_character_field(FieldName::try_from("borough").unwrap(), 20);
    let shp = dir.join("taxi_zones.shp");
    let mut w = shapefile::Writer::from_path(&shp, table).unwrap();
    let half = 10.0; // feet
    for (i, ((x, y), _)) in refs.iter().enumerate() {
        let pts = vec![
            Point::new(x - half, y - half),
            Point::new(x - half, y + half),
            Point::new(x + half, y + half),
            Point::new(x + half, y - half),
        ];
        let mut rec = Record::default();
        rec.insert(
            "LocationID".into(),
            FieldValue::Numeric(Some(i as f64 + 1.0)),
        );
        rec.insert(
            "zone".into(),
            FieldValue::Character(Some(format!("ref {i}"))),
        );
        rec.insert(
            "borough".into(),
            FieldValue::Character(Some("Manhattan".into())),
        );
        w.write_shape_and_record(&Polygon::new(PolygonRing::Outer(pts)), &rec)
            .unwrap();
    }
    drop(w);
    std::fs::write(dir.join("taxi_zones.prj"), TLC_PRJ).unwrap();
    let z = TaxiZones::read(&shp).unwrap();
    for (i, (_, (lon, lat))) in refs.iter().enumerate() {
        let zone = &z.zones()[i];
        let b = zone.bbox;
        let (clon, clat) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
        let dx = (clon - lon) * 111_320.0 * lat.to_radians().cos();
        let dy = (clat - lat) * 110_540.0;
        let err = (dx * dx + dy * dy).sqrt();
        // Well within the ~1 m asked: proj4rs matches PROJ to micrometres.
        assert!(
            err < 0.01,
            "reference {i}: ({clon}, {clat}) is {err:.4} m off"
        );
        assert_eq!(z.zone_at(*lon, *lat), Some(i as u32 + 1));
    }
}

/// `movi prepare` on the small real trips with `zones`, into `dir/S`.
fn prepare_with(zones: &Path, dir: &Path) -> std::process::Output {
    let d = data();
    movi()
        .args(["prepare", "--trips"])
        .arg(head998())
        .arg("--network")
        .arg(d.join("osm/manhattan.nodes.csv"))
        .arg("--zones")
        .arg(zones)
        .args(["--from", "2016-06-09", "--to", "2016-06-09", "--out"])
        .arg(dir.join("S"))
        .output()
        .unwrap()
}

/// A copy of the shapefile's parts `exts` in `dir/name/`.
fn subset(src: &Path, dir: &Path, name: &str, exts: &[&str]) -> PathBuf {
    let d = dir.join(name);
    std::fs::create_dir_all(&d).unwrap();
    for e in exts {
        std::fs::copy(
            src.join(format!("taxi_zones.{e}")),
            d.join(format!("taxi_zones.{e}")),
        )
        .unwrap();
    }
    d.join("taxi_zones.shp")
}

#[test]
fn prepare_reads_the_shapefile_and_records_all_its_parts() {
    let dir = temp_dir("zones_shp_prepare");
    let src = dir.join("src");
    std::fs::create_dir_all(&src).unwrap();
    let shp = write_tlc_shapefile(&src);
    let before = checksums(&src);
    let o = prepare_with(&shp, &dir);
    assert_ok(&o);
    assert_eq!(checksums(&src), before, "inputs untouched");
    // The scenario's input checksums cover the four files, not the .shp alone.
    let mut found = Vec::new();
    for e in std::fs::read_dir(dir.join("S")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().is_some_and(|x| x == "json") {
            let t = std::fs::read_to_string(&p).unwrap();
            found.extend(
                ["shp", "shx", "dbf", "prj"]
                    .iter()
                    .filter(|x| t.contains(&format!("taxi_zones.{x}")))
                    .map(|x| x.to_string()),
            );
        }
    }
    for x in ["shp", "shx", "dbf", "prj"] {
        assert!(found.iter().any(|f| f == x), "{x} not recorded: {found:?}");
    }
    assert_no_partials(&dir);
}

#[test]
fn broken_or_foreign_shapefiles_are_errors_naming_the_file() {
    let dir = temp_dir("zones_shp_bad");
    let src = dir.join("src");
    std::fs::create_dir_all(&src).unwrap();
    write_tlc_shapefile(&src);
    let all = ["shp", "shx", "dbf", "prj"];
    let cuts = [
        ("cut_shp", "shp", 300_000),
        ("cut_shx", "shx", 500),
        ("cut_dbf", "dbf", 2_000),
    ];
    let cut_names: Vec<String> = cuts
        .iter()
        .map(|(name, ext, _)| format!("{name}/taxi_zones.{ext}"))
        .collect();
    let mut cases: Vec<(PathBuf, Vec<&str>)> = vec![
        (
            subset(&src, &dir, "no_dbf", &["shp", "shx", "prj"]),
            vec!["no_dbf/taxi_zones.dbf", "missing", "LocationID"],
        ),
        (
            subset(&src, &dir, "no_shx", &["shp", "dbf", "prj"]),
            vec!["no_shx/taxi_zones.shx", "missing"],
        ),
        (
            subset(&src, &dir, "no_prj", &["shp", "shx", "dbf"]),
            vec!["no_prj/taxi_zones.prj", "coordinate system"],
        ),
        (
            zip_parts(
                &dir.join("no_shp.zip"),
                &parts(&src, "", &["shx", "dbf", "prj"]),
            ),
            vec!["no_shp.zip", "no .shp", "taxi_zones.dbf"],
        ),
        (
            zip_parts(
                &dir.join("zip_no_dbf.zip"),
                &parts(&src, "", &["shp", "shx", "prj"]),
            ),
            vec!["zip_no_dbf.zip", "taxi_zones.dbf missing"],
        ),
    ];
    // UTM zone 18N (EPSG:32618): a real system, not one movi reads.
    let utm = subset(&src, &dir, "utm", &all);
    std::fs::write(
        utm.with_extension("prj"),
        r#"PROJCS["WGS_1984_UTM_Zone_18N",GEOGCS["GCS_WGS_1984",DATUM["D_WGS_1984",SPHEROID["WGS_1984",6378137.0,298.257223563]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],PARAMETER["False_Easting",500000.0],PARAMETER["False_Northing",0.0],PARAMETER["Central_Meridian",-75.0],PARAMETER["Scale_Factor",0.9996],PARAMETER["Latitude_Of_Origin",0.0],UNIT["Meter",1.0]]"#,
    )
    .unwrap();
    cases.push((
        utm.clone(),
        vec![
            "utm/taxi_zones.prj",
            "WGS_1984_UTM_Zone_18N",
            "not supported",
            "EPSG:2263",
        ],
    ));
    let utm_files: Vec<(String, PathBuf)> = all
        .iter()
        .map(|e| (format!("taxi_zones.{e}"), utm.with_extension(e)))
        .collect();
    cases.push((
        zip_parts(&dir.join("utm.zip"), &utm_files),
        vec!["utm.zip", "taxi_zones.prj", "not supported"],
    ));
    // Points, not polygons.
    let pts = dir.join("points");
    std::fs::create_dir_all(&pts).unwrap();
    let table = TableWriterBuilder::new().add_numeric_field(
        FieldName::try_from("LocationID").unwrap(),
        4,
        0,
    );
    let mut w = shapefile::Writer::from_path(pts.join("taxi_zones.shp"), table).unwrap();
    let mut rec = Record::default();
    rec.insert("LocationID".into(), FieldValue::Numeric(Some(1.0)));
    w.write_shape_and_record(&Point::new(988_287.6, 212_091.2), &rec)
        .unwrap();
    drop(w);
    std::fs::write(pts.join("taxi_zones.prj"), TLC_PRJ).unwrap();
    cases.push((
        pts.join("taxi_zones.shp"),
        vec!["points/taxi_zones.shp", "Point", "polygons"],
    ));
    // Truncated parts (an interrupted download).
    for ((name, ext, keep), culprit) in cuts.iter().zip(&cut_names) {
        let shp = subset(&src, &dir, name, &all);
        let part = shp.with_extension(ext);
        let bytes = std::fs::read(&part).unwrap();
        std::fs::write(&part, &bytes[..*keep]).unwrap();
        cases.push((shp, vec![culprit.as_str(), "truncated"]));
    }
    // Not a zip at all, though named one.
    std::fs::write(dir.join("junk.zip"), b"PK\x03\x04 not really").unwrap();
    cases.push((dir.join("junk.zip"), vec!["junk.zip", "not a readable zip"]));
    // A .dbf alone.
    cases.push((
        src.join("taxi_zones.dbf"),
        vec!["taxi_zones.dbf", "give the .shp"],
    ));

    let before = checksums(&dir);
    for (zones, culprits) in &cases {
        let o = prepare_with(zones, &dir);
        for c in culprits {
            assert_refused(&o, c);
        }
        assert!(!dir.join("S").exists(), "{}", zones.display());
    }
    assert_eq!(checksums(&dir), before, "no input changed");
    assert_no_partials(&dir);
}
