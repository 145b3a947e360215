//! Loaders for the third-party recordings under `<shared>/data/` that the real-data tests
//! read in place (they are never copied into the repository; see `docs/real-data.md`).
//!
//! * `gaitmap-walk/`: two foot-mounted IMUs (204.8 Hz, m/s² and deg/s), heel and toe
//!   markers (100 Hz, mm) and the stride events, all as the CSV files are laid out there.
//! * `broad-02/`: one IMU (285.714 Hz, m/s² and rad/s) with its optical orientation
//!   quaternion on the IMU clock (NaN while occluded) and the `movement` flag.
//!
//! The shared directory is `KFTUNE_SHARED_DIR` when that variable is set (pointing it at a
//! missing directory is how the skip path is exercised), otherwise `<repo>/../shared`
//! ([`super::shared_dir`]). A missing directory or data set is a reason to skip, returned as
//! [`Missing`]; a present but malformed file is an error and fails the test.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// The environment variable that overrides where the shared directory is looked for.
pub const SHARED_DIR_VARIABLE: &str = "KFTUNE_SHARED_DIR";

/// The environment variable that turns a missing data set from a skip into a failure. CI
/// (`.ci/run`) sets it, because cargo hides a skipped test's message behind "ok".
pub const REQUIRE_SHARED_VARIABLE: &str = "KFTUNE_REQUIRE_SHARED";

/// Whether a missing data set must fail the test: [`REQUIRE_SHARED_VARIABLE`] set to
/// anything but empty or `0`.
pub fn shared_data_required(value: Option<&std::ffi::OsStr>) -> bool {
    value.is_some_and(|v| !v.is_empty() && v != "0")
}

/// Why a data set is not available: a test prints this and returns (skips).
#[derive(Debug)]
pub struct Missing(pub String);

/// The shared directory given an explicit override (the value of [`SHARED_DIR_VARIABLE`]),
/// or the default `<repo>/../shared` when there is none.
pub fn resolve_shared_dir(override_dir: Option<&Path>) -> Result<PathBuf, Missing> {
    match override_dir {
        Some(dir) if dir.is_dir() => Ok(dir.to_path_buf()),
        Some(dir) => Err(Missing(format!(
            "{SHARED_DIR_VARIABLE}={} is not a directory, so the shared recordings are absent",
            dir.display()
        ))),
        None => super::shared_dir().ok_or_else(|| {
            Missing(format!(
                "no shared directory at {}/../../shared (a fresh clone has none; set {SHARED_DIR_VARIABLE} to use \
                 another place)",
                env!("CARGO_MANIFEST_DIR")
            ))
        }),
    }
}

/// The directory of one shared data set, e.g. `data_set_dir(None, "gaitmap-walk")`, under
/// the shared directory `override_dir` names (or the default one).
pub fn data_set_dir(override_dir: Option<&Path>, name: &str) -> Result<PathBuf, Missing> {
    let dir = resolve_shared_dir(override_dir)?.join("data").join(name);
    if dir.is_dir() { Ok(dir) } else { Err(Missing(format!("data set {} is absent", dir.display()))) }
}

/// A data set that either loaded, is absent (skip) or is malformed (a failure).
pub enum Loaded<T> {
    Present(T),
    Absent(Missing),
}

/// Load a data set from where the environment says ([`SHARED_DIR_VARIABLE`],
/// [`REQUIRE_SHARED_VARIABLE`]); see [`load_from`].
pub fn load<T>(name: &str, read: impl FnOnce(&Path) -> Result<T, String>) -> Loaded<T> {
    let override_dir = std::env::var_os(SHARED_DIR_VARIABLE).map(PathBuf::from);
    let required = shared_data_required(std::env::var_os(REQUIRE_SHARED_VARIABLE).as_deref());
    load_from(override_dir.as_deref(), required, name, read)
}

/// Load a data set, turning an absent directory into [`Loaded::Absent`] — or into a panic
/// when it is `required` — and any load error into a panic naming the file.
pub fn load_from<T>(
    override_dir: Option<&Path>,
    required: bool,
    name: &str,
    read: impl FnOnce(&Path) -> Result<T, String>,
) -> Loaded<T> {
    match data_set_dir(override_dir, name) {
        Err(missing) if required => {
            panic!("{name}: {} and {REQUIRE_SHARED_VARIABLE} is set, so this test must not skip", missing.0)
        }
        Err(missing) => Loaded::Absent(missing),
        Ok(dir) => match read(&dir) {
            Ok(data) => Loaded::Present(data),
            Err(e) => panic!("{name}: {e}"),
        },
    }
}

/// All rows of a CSV file as strings, without header interpretation.
fn read_rows(path: &Path) -> Result<Vec<csv::StringRecord>, String> {
    let mut reader =
        csv::ReaderBuilder::new().has_headers(false).from_path(path).map_err(|e| format!("{}: {e}", path.display()))?;
    reader.records().collect::<Result<Vec<_>, _>>().map_err(|e| format!("{}: {e}", path.display()))
}

/// Parse one numeric field; `nan` is accepted (the BROAD export marks occlusions so).
fn number(path: &Path, row: usize, column: &str, field: &str) -> Result<f64, String> {
    field.trim().parse::<f64>().map_err(|_| {
        format!("{}: row {}, column {column}: expected a number, found {field:?}", path.display(), row + 1)
    })
}

/// A CSV table whose columns are named by the header rows joined with `/` (one header row:
/// `time_s`; two header rows: `left_sensor/acc_x`).
struct Table {
    path: PathBuf,
    columns: HashMap<String, usize>,
    rows: Vec<csv::StringRecord>,
    header_rows: usize,
}

impl Table {
    fn read(path: &Path, header_rows: usize) -> Result<Self, String> {
        let mut rows = read_rows(path)?;
        if rows.len() <= header_rows {
            return Err(format!(
                "{}: expected {header_rows} header rows and data, found {} rows",
                path.display(),
                rows.len()
            ));
        }
        let data = rows.split_off(header_rows);
        let width = rows[0].len();
        let columns = (0..width)
            .map(|c| {
                let name: Vec<&str> = rows.iter().map(|r| r.get(c).unwrap_or("").trim()).collect();
                (name.join("/"), c)
            })
            .collect();
        Ok(Self { path: path.to_path_buf(), columns, rows: data, header_rows })
    }

    fn column(&self, name: &str) -> Result<Vec<f64>, String> {
        let &c = self.columns.get(name).ok_or_else(|| format!("{}: no column {name:?}", self.path.display()))?;
        self.rows
            .iter()
            .enumerate()
            .map(|(r, rec)| {
                let field = rec.get(c).ok_or_else(|| {
                    format!("{}: row {} has no column {name:?}", self.path.display(), r + self.header_rows + 1)
                })?;
                number(&self.path, r + self.header_rows, name, field)
            })
            .collect()
    }

    fn text_column(&self, name: &str) -> Result<Vec<String>, String> {
        let &c = self.columns.get(name).ok_or_else(|| format!("{}: no column {name:?}", self.path.display()))?;
        Ok(self.rows.iter().map(|rec| rec.get(c).unwrap_or("").trim().to_string()).collect())
    }

    fn xyz(&self, prefix: &str, suffix: &str) -> Result<[Vec<f64>; 3], String> {
        Ok([
            self.column(&format!("{prefix}x{suffix}"))?,
            self.column(&format!("{prefix}y{suffix}"))?,
            self.column(&format!("{prefix}z{suffix}"))?,
        ])
    }
}

/// Which foot.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Side {
    Left,
    Right,
}

impl Side {
    pub const BOTH: [Side; 2] = [Side::Left, Side::Right];

    pub fn name(self) -> &'static str {
        match self {
            Side::Left => "left",
            Side::Right => "right",
        }
    }

    /// The marker-name prefix (`L_TOE`).
    fn marker_prefix(self) -> &'static str {
        match self {
            Side::Left => "L",
            Side::Right => "R",
        }
    }
}

/// One stride from mid-stance to the next mid-stance (gaitmap's `min_vel` strides), in IMU
/// samples.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stride {
    pub id: usize,
    pub start: usize,
    pub end: usize,
}

/// One foot of the gaitmap walk.
#[derive(Clone, Debug)]
pub struct GaitmapFoot {
    pub side: Side,
    /// Accelerometer x, y, z in the shoe sensor's frame, m/s² (204.8 Hz).
    pub acc: [Vec<f64>; 3],
    /// Gyroscope x, y, z, deg/s (204.8 Hz).
    pub gyr: [Vec<f64>; 3],
    /// Toe marker x, y, z, mm (100 Hz).
    pub toe_mm: [Vec<f64>; 3],
    /// Heel marker (`FCC`) x, y, z, mm (100 Hz).
    pub heel_mm: [Vec<f64>; 3],
    /// Strides in time order.
    pub strides: Vec<Stride>,
}

/// The gaitmap example walk.
#[derive(Clone, Debug)]
pub struct GaitmapWalk {
    pub imu_rate_hz: f64,
    pub mocap_rate_hz: f64,
    pub feet: Vec<GaitmapFoot>,
}

/// The gaitmap walk's IMU rate (the file has no time column).
pub const GAITMAP_IMU_RATE_HZ: f64 = 204.8;
/// The gaitmap walk's motion-capture rate.
pub const GAITMAP_MOCAP_RATE_HZ: f64 = 100.0;

/// Read `gaitmap-walk/` (the directory given).
pub fn read_gaitmap(dir: &Path) -> Result<GaitmapWalk, String> {
    let imu = Table::read(&dir.join("imu_sample.csv"), 2)?;
    let mocap = Table::read(&dir.join("mocap_sample.csv"), 2)?;
    let events = Table::read(&dir.join("stride_events_sample.csv"), 1)?;
    let (ids, feet, starts, ends) =
        (events.column("s_id")?, events.text_column("foot")?, events.column("start")?, events.column("end")?);
    let imu_len = imu.rows.len();
    let mut out = Vec::new();
    for side in Side::BOTH {
        let sensor = format!("{}_sensor/", side.name());
        let marker = side.marker_prefix();
        let mut strides: Vec<Stride> = (0..ids.len())
            .filter(|&r| feet[r] == side.name())
            .map(|r| Stride { id: ids[r] as usize, start: starts[r] as usize, end: ends[r] as usize })
            .collect();
        strides.sort_by_key(|s| s.start);
        if let Some(bad) = strides.iter().find(|s| s.start >= s.end || s.end >= imu_len) {
            return Err(format!(
                "stride {} ({}..{}) is empty or beyond the {imu_len} IMU samples",
                bad.id, bad.start, bad.end
            ));
        }
        out.push(GaitmapFoot {
            side,
            acc: imu.xyz(&format!("{sensor}acc_"), "")?,
            gyr: imu.xyz(&format!("{sensor}gyr_"), "")?,
            toe_mm: [
                mocap.column(&format!("{marker}_TOE/x"))?,
                mocap.column(&format!("{marker}_TOE/y"))?,
                mocap.column(&format!("{marker}_TOE/z"))?,
            ],
            heel_mm: [
                mocap.column(&format!("{marker}_FCC/x"))?,
                mocap.column(&format!("{marker}_FCC/y"))?,
                mocap.column(&format!("{marker}_FCC/z"))?,
            ],
            strides,
        });
    }
    Ok(GaitmapWalk { imu_rate_hz: GAITMAP_IMU_RATE_HZ, mocap_rate_hz: GAITMAP_MOCAP_RATE_HZ, feet: out })
}

/// BROAD trial 02 ("undisturbed slow rotation B").
#[derive(Clone, Debug)]
pub struct BroadTrial {
    pub time_s: Vec<f64>,
    /// Accelerometer x, y, z, m/s².
    pub acc: [Vec<f64>; 3],
    /// Gyroscope x, y, z, rad/s.
    pub gyr: [Vec<f64>; 3],
    /// Optical orientation (w, x, y, z) of the IMU frame in the East-North-Up frame; NaN while
    /// the markers are occluded.
    pub opt_quat: Vec<[f64; 4]>,
    /// True where the benchmark evaluates errors (the body is being moved).
    pub movement: Vec<bool>,
}

impl BroadTrial {
    pub fn len(&self) -> usize {
        self.time_s.len()
    }

    /// The sample rate from the time stamps.
    pub fn rate_hz(&self) -> f64 {
        (self.len() - 1) as f64 / (self.time_s[self.len() - 1] - self.time_s[0])
    }
}

/// The one CSV file of `broad-02/`.
pub const BROAD_FILE: &str = "trial02_undisturbed_slow_rotation_B.csv";

/// Read `broad-02/` (the directory given).
pub fn read_broad(dir: &Path) -> Result<BroadTrial, String> {
    let t = Table::read(&dir.join(BROAD_FILE), 1)?;
    let quat = [t.column("opt_quat_w")?, t.column("opt_quat_x")?, t.column("opt_quat_y")?, t.column("opt_quat_z")?];
    let movement = t.column("movement")?;
    if let Some(r) = movement.iter().position(|&m| m != 0.0 && m != 1.0) {
        return Err(format!("{BROAD_FILE}: row {}: movement must be 0 or 1, found {}", r + 2, movement[r]));
    }
    let time_s = t.column("time_s")?;
    if let Some(r) = time_s.windows(2).position(|w| w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater)) {
        return Err(format!("{BROAD_FILE}: row {}: time_s does not increase", r + 3));
    }
    Ok(BroadTrial {
        time_s,
        acc: t.xyz("acc_", "_mps2")?,
        gyr: t.xyz("gyr_", "_radps")?,
        opt_quat: (0..quat[0].len()).map(|k| [quat[0][k], quat[1][k], quat[2][k], quat[3][k]]).collect(),
        movement: movement.iter().map(|&m| m == 1.0).collect(),
    })
}
