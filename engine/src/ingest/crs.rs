//! Coordinate systems of zone shapefiles: the `.prj` (ESRI / OGC WKT 1) read into one of
//! the few systems movi supports, and the reprojection of their coordinates to lon/lat.
//!
//! Supported, checked by their parameters rather than their names (the same system has
//! several names: ESRI's `NAD_1983_StatePlane_New_York_Long_Island_FIPS_3104_Feet`,
//! EPSG's `NAD83 / New York Long Island (ftUS)`):
//! - the TLC's own EPSG:2263, NAD83 / New York Long Island State Plane (Lambert conformal
//!   conic), in US survey feet, and the same zone in metres (EPSG:32118) or in
//!   international feet;
//! - geographic lon/lat in degrees on WGS84 or NAD83 (EPSG:4326, EPSG:4269).
//!
//! NAD83 is taken as WGS84: in New York they differ by about a metre (the null
//! transformation PROJ applies by default too), far below a grid cell. Anything else is
//! refused with the name and the parameter that differ, never guessed.

use proj4rs::proj::Proj;

/// What the supported systems are, for error messages.
pub const SUPPORTED: &str = "EPSG:2263 (NAD83 / New York Long Island State Plane, US survey \
     feet: the TLC's own taxi_zones.prj; also that zone in metres, EPSG:32118) and geographic \
     lon/lat in degrees on WGS84 or NAD83 (EPSG:4326, EPSG:4269)";

/// EPSG:2263's parameters (EPSG dataset; the TLC's .prj gives the same to 14 digits).
const NY_LONG_ISLAND: Lcc = Lcc {
    lat_0: 40.0 + 10.0 / 60.0,
    lon_0: -74.0,
    lat_1: 40.0 + 40.0 / 60.0,
    lat_2: 41.0 + 2.0 / 60.0,
    x_0_m: 300_000.0,
    y_0_m: 0.0,
};

/// One US survey foot in metres (exactly 1200 / 3937).
pub const US_FOOT_M: f64 = 1200.0 / 3937.0;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Lcc {
    lat_0: f64,
    lon_0: f64,
    lat_1: f64,
    lat_2: f64,
    x_0_m: f64,
    y_0_m: f64,
}

/// A coordinate system movi can read zones in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ZoneCrs {
    /// Lon/lat in degrees (WGS84 or NAD83).
    LonLat,
    /// NY Long Island State Plane, in a linear unit of `unit_m` metres (EPSG:2263: the US
    /// survey foot).
    NyLongIsland {
        /// The linear unit in metres.
        unit_m: f64,
    },
}

/// A WKT 1 node: `NAME[arg, ...]`.
#[derive(Debug, Clone, PartialEq)]
enum Wkt {
    Node(String, Vec<Wkt>),
    Text(String),
    Number(f64),
}

impl Wkt {
    fn name(&self) -> &str {
        match self {
            Wkt::Node(n, _) => n,
            _ => "",
        }
    }
    fn args(&self) -> &[Wkt] {
        match self {
            Wkt::Node(_, a) => a,
            _ => &[],
        }
    }
    /// The first child node called `name` (case-insensitive).
    fn child(&self, name: &str) -> Option<&Wkt> {
        self.args()
            .iter()
            .find(|a| a.name().eq_ignore_ascii_case(name))
    }
    /// The first text argument (a node's own name, e.g. `PROJCS["this", ...]`).
    fn label(&self) -> &str {
        self.args()
            .iter()
            .find_map(|a| match a {
                Wkt::Text(t) => Some(t.as_str()),
                _ => None,
            })
            .unwrap_or("")
    }
    /// The first number argument (`UNIT["Foot_US", 0.3048006096012192]`).
    fn number(&self) -> Option<f64> {
        self.args().iter().find_map(|a| match a {
            Wkt::Number(x) => Some(*x),
            _ => None,
        })
    }
}

/// Parses WKT 1 text. Errors say where it stopped making sense.
fn parse_wkt(text: &str) -> Result<Wkt, String> {
    let s: Vec<char> = text.trim().trim_start_matches('\u{feff}').chars().collect();
    let mut i = 0;
    let node = parse_node(&s, &mut i, 0)?;
    skip_ws(&s, &mut i);
    if i < s.len() {
        return Err(format!("unexpected text after the WKT at character {i}"));
    }
    Ok(node)
}

fn skip_ws(s: &[char], i: &mut usize) {
    while *i < s.len() && s[*i].is_whitespace() {
        *i += 1;
    }
}

fn parse_node(s: &[char], i: &mut usize, depth: usize) -> Result<Wkt, String> {
    if depth > 32 {
        return Err("WKT nested too deeply".into());
    }
    skip_ws(s, i);
    let start = *i;
    while *i < s.len() && (s[*i].is_alphanumeric() || s[*i] == '_') {
        *i += 1;
    }
    if *i == start {
        return Err(format!("expected a WKT keyword at character {start}"));
    }
    let name: String = s[start..*i].iter().collect();
    skip_ws(s, i);
    let close = match s.get(*i) {
        Some('[') => ']',
        Some('(') => ')',
        // A bare keyword (`AXIS["X", EAST]`).
        _ => return Ok(Wkt::Node(name, Vec::new())),
    };
    *i += 1;
    let mut args = Vec::new();
    loop {
        skip_ws(s, i);
        match s.get(*i) {
            None => return Err(format!("`{name}[` is never closed")),
            Some(&c) if c == close => {
                *i += 1;
                return Ok(Wkt::Node(name, args));
            }
            Some(',') => *i += 1,
            Some('"') => {
                *i += 1;
                let mut t = String::new();
                loop {
                    match s.get(*i) {
                        None => return Err("unterminated string".into()),
                        // `""` is an escaped quote.
                        Some('"') if s.get(*i + 1) == Some(&'"') => {
                            t.push('"');
                            *i += 2;
                        }
                        Some('"') => {
                            *i += 1;
                            break;
                        }
                        Some(&c) => {
                            t.push(c);
                            *i += 1;
                        }
                    }
                }
                args.push(Wkt::Text(t));
            }
            Some(c) if c.is_ascii_digit() || matches!(c, '-' | '+' | '.') => {
                let start = *i;
                while *i < s.len()
                    && (s[*i].is_ascii_digit() || matches!(s[*i], '-' | '+' | '.' | 'e' | 'E'))
                {
                    *i += 1;
                }
                let t: String = s[start..*i].iter().collect();
                let x: f64 = t
                    .parse()
                    .map_err(|_| format!("`{t}` in `{name}` is not a number"))?;
                args.push(Wkt::Number(x));
            }
            Some(_) => args.push(parse_node(s, i, depth + 1)?),
        }
    }
}

/// Lower case, letters and digits only: `Standard_Parallel_1` and `standard parallel 1`
/// compare equal.
fn norm(s: &str) -> String {
    s.chars()
        .filter(char::is_ascii_alphanumeric)
        .map(|c| c.to_ascii_lowercase())
        .collect()
}

/// The datum of a GEOGCS node, when it is WGS84 or NAD83 (any realisation).
fn check_datum(geogcs: &Wkt) -> Result<(), String> {
    let datum = geogcs
        .child("DATUM")
        .ok_or("its GEOGCS has no DATUM")?
        .label();
    let d = norm(datum);
    // `D_North_American_1983`, `North_American_Datum_1983`, `NAD83`, `D_WGS_1984`, ...
    let ok = ["wgs1984", "wgs84", "worldgeodeticsystem1984", "nad83"]
        .iter()
        .any(|k| d.contains(k))
        || (d.contains("northamerican") && d.contains("1983"));
    if ok {
        Ok(())
    } else {
        Err(format!("datum `{datum}` (WGS84 or NAD83 expected)"))
    }
}

fn check_degrees(geogcs: &Wkt) -> Result<(), String> {
    if let Some(u) = geogcs.child("UNIT")
        && let Some(f) = u.number()
        && (f - std::f64::consts::PI / 180.0).abs() > 1e-12
    {
        return Err(format!(
            "angular unit `{}` = {f} rad (degrees expected)",
            u.label()
        ));
    }
    if let Some(p) = geogcs.child("PRIMEM")
        && p.number().is_some_and(|x| x != 0.0)
    {
        return Err(format!(
            "prime meridian `{}` (Greenwich expected)",
            p.label()
        ));
    }
    Ok(())
}

impl ZoneCrs {
    /// Reads a `.prj`. The error says what the file holds and why it is not supported.
    pub fn from_prj(text: &str) -> Result<Self, String> {
        let wkt = parse_wkt(text).map_err(|e| format!("not readable as WKT: {e}"))?;
        let name = wkt.label().to_string();
        let kind = wkt.name().to_ascii_uppercase();
        let unsupported =
            |why: String| format!("coordinate system `{name}` is not supported ({why})");
        match kind.as_str() {
            "GEOGCS" => {
                check_datum(&wkt).map_err(unsupported)?;
                check_degrees(&wkt).map_err(unsupported)?;
                Ok(ZoneCrs::LonLat)
            }
            "PROJCS" => {
                let geogcs = wkt
                    .child("GEOGCS")
                    .ok_or_else(|| unsupported("no GEOGCS".into()))?;
                check_datum(geogcs).map_err(unsupported)?;
                check_degrees(geogcs).map_err(unsupported)?;
                let projection = wkt.child("PROJECTION").map(Wkt::label).unwrap_or("");
                if !matches!(
                    norm(projection).as_str(),
                    "lambertconformalconic" | "lambertconformalconic2sp"
                ) {
                    return Err(unsupported(format!("projection `{projection}`")));
                }
                // The linear unit is the PROJCS's own UNIT (the GEOGCS has the angular one).
                let unit_m = wkt
                    .child("UNIT")
                    .and_then(Wkt::number)
                    .filter(|u| u.is_finite() && *u > 0.0)
                    .ok_or_else(|| unsupported("no linear UNIT".into()))?;
                let param = |key: &str| -> Result<f64, String> {
                    wkt.args()
                        .iter()
                        .filter(|a| a.name().eq_ignore_ascii_case("PARAMETER"))
                        .find(|a| norm(a.label()) == key)
                        .and_then(Wkt::number)
                        .ok_or_else(|| unsupported(format!("no PARAMETER {key}")))
                };
                let got = Lcc {
                    lat_0: param("latitudeoforigin")?,
                    lon_0: param("centralmeridian")?,
                    lat_1: param("standardparallel1")?,
                    lat_2: param("standardparallel2")?,
                    x_0_m: param("falseeasting")? * unit_m,
                    y_0_m: param("falsenorthing")? * unit_m,
                };
                let e = NY_LONG_ISLAND;
                // The two standard parallels in either order; degrees to 1e-7 (1 cm),
                // offsets to 1 mm.
                let (lo, hi) = (got.lat_1.min(got.lat_2), got.lat_1.max(got.lat_2));
                let checks = [
                    ("Latitude_Of_Origin", got.lat_0, e.lat_0, 1e-7),
                    ("Central_Meridian", got.lon_0, e.lon_0, 1e-7),
                    ("Standard_Parallel (south)", lo, e.lat_1, 1e-7),
                    ("Standard_Parallel (north)", hi, e.lat_2, 1e-7),
                    ("False_Easting (m)", got.x_0_m, e.x_0_m, 1e-3),
                    ("False_Northing (m)", got.y_0_m, e.y_0_m, 1e-3),
                ];
                for (what, g, want, tol) in checks {
                    if (g - want).abs() > tol {
                        return Err(unsupported(format!(
                            "a Lambert conformal conic, but not the New York Long Island \
                             zone: {what} = {g}, EPSG:2263 has {want}"
                        )));
                    }
                }
                Ok(ZoneCrs::NyLongIsland { unit_m })
            }
            other => Err(unsupported(format!(
                "a `{other}`; a shapefile's .prj is WKT 1, starting PROJCS[ or GEOGCS["
            ))),
        }
    }

    /// A converter to lon/lat degrees.
    pub fn to_lonlat(self) -> Result<Reprojection, String> {
        match self {
            ZoneCrs::LonLat => Ok(Reprojection { projs: None }),
            ZoneCrs::NyLongIsland { unit_m } => {
                let e = NY_LONG_ISLAND;
                let def = format!(
                    "+proj=lcc +lat_1={} +lat_2={} +lat_0={} +lon_0={} +x_0={} +y_0={} \
                     +ellps=GRS80 +towgs84=0,0,0 +to_meter={unit_m} +no_defs",
                    e.lat_1, e.lat_2, e.lat_0, e.lon_0, e.x_0_m, e.y_0_m
                );
                let from = Proj::from_proj_string(&def).map_err(|x| format!("{def}: {x}"))?;
                let to =
                    Proj::from_proj_string("+proj=longlat +ellps=GRS80 +towgs84=0,0,0 +no_defs")
                        .map_err(|x| x.to_string())?;
                Ok(Reprojection {
                    projs: Some((from, to)),
                })
            }
        }
    }
}

/// Converts a file's coordinates to lon/lat degrees.
#[derive(Debug)]
pub struct Reprojection {
    projs: Option<(Proj, Proj)>,
}

impl Reprojection {
    /// Reprojects points in place to (lon, lat) degrees; an error names the first point
    /// that does not convert (outside the projection's domain, or not finite).
    pub fn apply(&self, points: &mut [(f64, f64)]) -> Result<(), String> {
        if let Some(bad) = points
            .iter()
            .find(|p| !(p.0.is_finite() && p.1.is_finite()))
        {
            return Err(format!("coordinate {bad:?} is not a number"));
        }
        let Some((from, to)) = &self.projs else {
            return Ok(());
        };
        for p in points.iter_mut() {
            let (x, y) = *p;
            let mut q = (x, y);
            proj4rs::transform::transform(from, to, &mut q)
                .map_err(|e| format!("coordinate ({x}, {y}) does not convert: {e}"))?;
            let (lon, lat) = (q.0.to_degrees(), q.1.to_degrees());
            if !(lon.is_finite() && lat.is_finite() && lat.abs() <= 90.0) {
                return Err(format!("coordinate ({x}, {y}) does not convert to lon/lat"));
            }
            *p = (lon, lat);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The TLC's taxi_zones.prj (ESRI WKT 1).
    const TLC_PRJ: &str = r#"PROJCS["NAD_1983_StatePlane_New_York_Long_Island_FIPS_3104_Feet",GEOGCS["GCS_North_American_1983",DATUM["D_North_American_1983",SPHEROID["GRS_1980",6378137.0,298.257222101]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]],PROJECTION["Lambert_Conformal_Conic"],PARAMETER["False_Easting",984250.0],PARAMETER["False_Northing",0.0],PARAMETER["Central_Meridian",-74.0],PARAMETER["Standard_Parallel_1",40.66666666666666],PARAMETER["Standard_Parallel_2",41.03333333333333],PARAMETER["Latitude_Of_Origin",40.16666666666666],UNIT["Foot_US",0.3048006096012192]]"#;

    #[test]
    fn the_tlc_prj_and_its_epsg_and_metre_forms_are_read() {
        let c = ZoneCrs::from_prj(TLC_PRJ).unwrap();
        assert!(
            matches!(c, ZoneCrs::NyLongIsland { unit_m } if (unit_m - US_FOOT_M).abs() < 1e-12)
        );
        // GDAL's form, metres (EPSG:32118), parallels the other way round.
        let m = r#"PROJCS["NAD83 / New York Long Island",GEOGCS["NAD83",DATUM["North_American_Datum_1983",SPHEROID["GRS 1980",6378137,298.257222101,AUTHORITY["EPSG","7019"]],AUTHORITY["EPSG","6269"]],PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],PROJECTION["Lambert_Conformal_Conic_2SP"],PARAMETER["standard_parallel_1",41.03333333333333],PARAMETER["standard_parallel_2",40.66666666666666],PARAMETER["latitude_of_origin",40.16666666666666],PARAMETER["central_meridian",-74],PARAMETER["false_easting",300000],PARAMETER["false_northing",0],UNIT["metre",1,AUTHORITY["EPSG","9001"]],AXIS["X",EAST],AXIS["Y",NORTH],AUTHORITY["EPSG","32118"]]"#;
        assert_eq!(
            ZoneCrs::from_prj(m).unwrap(),
            ZoneCrs::NyLongIsland { unit_m: 1.0 }
        );
        let wgs = r#"GEOGCS["GCS_WGS_1984",DATUM["D_WGS_1984",SPHEROID["WGS_1984",6378137.0,298.257223563]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]]"#;
        assert_eq!(ZoneCrs::from_prj(wgs).unwrap(), ZoneCrs::LonLat);
    }

    #[test]
    fn other_systems_are_refused_naming_what_differs() {
        // NY Central zone (EPSG:2261): another central meridian.
        let central = TLC_PRJ
            .replace("Long_Island_FIPS_3104", "Central_FIPS_3102")
            .replace("-74.0", "-76.58333333333333");
        let e = ZoneCrs::from_prj(&central).unwrap_err();
        assert!(
            e.contains("Central_FIPS_3102") && e.contains("Central_Meridian"),
            "{e}"
        );
        let utm = r#"PROJCS["WGS_1984_UTM_Zone_18N",GEOGCS["GCS_WGS_1984",DATUM["D_WGS_1984",SPHEROID["WGS_1984",6378137.0,298.257223563]],PRIMEM["Greenwich",0.0],UNIT["Degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],PARAMETER["False_Easting",500000.0],PARAMETER["False_Northing",0.0],PARAMETER["Central_Meridian",-75.0],PARAMETER["Scale_Factor",0.9996],PARAMETER["Latitude_Of_Origin",0.0],UNIT["Meter",1.0]]"#;
        let e = ZoneCrs::from_prj(utm).unwrap_err();
        assert!(
            e.contains("WGS_1984_UTM_Zone_18N") && e.contains("Transverse_Mercator"),
            "{e}"
        );
        let nad27 = TLC_PRJ.replace("D_North_American_1983", "D_North_American_1927");
        assert!(ZoneCrs::from_prj(&nad27).unwrap_err().contains("1927"));
        for bad in ["", "PROJCS[", "hello world", "PROJCS[\"x\",UNIT[\"m\",1e]]"] {
            assert!(ZoneCrs::from_prj(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn the_false_origin_maps_to_the_projection_origin() {
        // By EPSG:2263's definition, (984250 ftUS, 0) is 40°10'N 74°W.
        let r = ZoneCrs::from_prj(TLC_PRJ).unwrap().to_lonlat().unwrap();
        let mut p = [(984_250.0, 0.0)];
        r.apply(&mut p).unwrap();
        assert!(
            (p[0].0 + 74.0).abs() < 1e-9 && (p[0].1 - (40.0 + 10.0 / 60.0)).abs() < 1e-9,
            "{p:?}"
        );
        let mut nan = [(f64::NAN, 0.0)];
        assert!(r.apply(&mut nan).is_err());
    }
}
