//! ROS 2 bags as transitions (docs/design.md §5.1d): an MCAP container of CDR-encoded pose and
//! velocity-command messages, resampled at the control period into (state, action, next state)
//! rows. The body is read through the `mcap` crate's sans-io reader, so memory holds one chunk,
//! the reorder window and one pose interval's commands, whatever the file's length.

use super::error::IngestError;
use super::ros2::{
    decode_cdr, Odometry, Pose, PoseStamped, Quaternion, StdString, Twist, TwistStamped, Vector3,
};
use causalnav_core::estimate::{Schema, Terminal, Transition};
use mcap::sans_io::{LinearReaderOptions, MessageReadEvent, MessageReader};
use serde::{Deserialize, Serialize};
use std::cmp::Reverse;
use std::collections::{BTreeMap, BinaryHeap, HashMap, VecDeque};
use std::f64::consts::PI;

/// A record (chunk, schema, channel) larger than this is refused, bounding the reader's buffers
/// against a hostile or corrupt length field.
const MAX_MCAP_RECORD: usize = 256 << 20;

/// The upload route's query for an MCAP body: which topics hold what, and how to resample.
/// Every field is optional; the defaults are those of docs/design.md §5.1d.
#[derive(Debug, Default, Clone, Deserialize, Serialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct McapQuery {
    /// Topic of the pose: nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped (default `/odom`).
    pub pose_topic: Option<String>,
    /// Topic of the command: geometry_msgs/msg/Twist or TwistStamped (default `/cmd_vel`).
    pub command_topic: Option<String>,
    /// Control period to resample at, in seconds (default 0.1).
    pub period: Option<f64>,
    /// A pose gap longer than this (seconds) starts a new episode, and a command older than this
    /// is stale (default 5 periods).
    pub gap: Option<f64>,
    /// Largest distance, in action-parameter units, from a command to its nearest action
    /// (default 0.05); ticks beyond it are counted and not stored.
    pub tolerance: Option<f64>,
    /// Messages may arrive out of log-time order by up to this many seconds (default 1).
    pub reorder: Option<f64>,
    /// Pose field per state dimension, comma-separated (`x,y,yaw`; default: the dimensions' names).
    pub state: Option<String>,
    /// Twist field per action parameter, comma-separated (`linear.x,angular.z`; default: the
    /// parameters' names, with `v` read as `linear.x` and `w` as `angular.z`).
    pub command: Option<String>,
    /// The feature of every row, comma-separated numbers (required when the schema has features).
    pub feature: Option<String>,
    /// Episode names are this, a dash and a counter (default `mcap`).
    pub episode: Option<String>,
    /// Topic of episode ends: std_msgs/msg/String whose data is `failure` or `goal` (default:
    /// none read). The transition arriving at the first tick at or after such a message is
    /// marked with it, and the episode ends there.
    pub terminal_topic: Option<String>,
}

/// A pose-derived quantity a state dimension can hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum PoseField {
    X,
    Y,
    Z,
    Roll,
    Pitch,
    Yaw,
    Vx,
    Vy,
    Vz,
    Wx,
    Wy,
    Wz,
}

const POSE_FIELDS: usize = 12;
const POSE_NAMES: &str = "x, y, z, roll, pitch, yaw (or heading), vx, vy, vz, wx, wy, wz";

impl PoseField {
    fn parse(name: &str) -> Option<Self> {
        Some(match name.trim().to_ascii_lowercase().as_str() {
            "x" => Self::X,
            "y" => Self::Y,
            "z" => Self::Z,
            "roll" => Self::Roll,
            "pitch" => Self::Pitch,
            "yaw" | "heading" | "theta" => Self::Yaw,
            "vx" => Self::Vx,
            "vy" => Self::Vy,
            "vz" => Self::Vz,
            "wx" => Self::Wx,
            "wy" => Self::Wy,
            "wz" | "yaw_rate" => Self::Wz,
            _ => return None,
        })
    }

    fn index(self) -> usize {
        self as usize
    }

    fn is_angle(self) -> bool {
        matches!(self, Self::Roll | Self::Pitch | Self::Yaw)
    }

    /// Only Odometry carries a velocity.
    fn is_velocity(self) -> bool {
        self.index() >= Self::Vx.index()
    }
}

const TWIST_NAMES: &str =
    "linear.x (or v, vx), linear.y (vy), linear.z (vz), angular.x, angular.y, angular.z (w, wz, omega)";

fn twist_field(name: &str) -> Option<usize> {
    Some(match name.trim().to_ascii_lowercase().as_str() {
        "linear.x" | "v" | "vx" => 0,
        "linear.y" | "vy" => 1,
        "linear.z" | "vz" => 2,
        "angular.x" => 3,
        "angular.y" => 4,
        "angular.z" | "w" | "wz" | "omega" | "yaw_rate" => 5,
        _ => return None,
    })
}

/// The resolved mapping: the query checked against the dataset's schema.
#[derive(Debug, Clone)]
pub(super) struct McapMapping {
    pose_topic: String,
    command_topic: String,
    period_ns: u64,
    gap_ns: u64,
    tolerance: f64,
    reorder_ns: u64,
    state: Vec<PoseField>,
    command: Vec<usize>,
    feature: Vec<f64>,
    episode: String,
    terminal_topic: Option<String>,
}

fn mapping_error(field: &str, reason: impl Into<String>) -> IngestError {
    IngestError::Mapping {
        field: field.to_owned(),
        reason: reason.into(),
    }
}

fn seconds(field: &str, value: Option<f64>, default: f64) -> Result<f64, IngestError> {
    let v = value.unwrap_or(default);
    if !(v.is_finite() && v > 0.0 && v <= 3600.0) {
        return Err(mapping_error(
            field,
            format!("{v} is not in (0, 3600] seconds"),
        ));
    }
    Ok(v)
}

fn nanos(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

impl McapMapping {
    /// Check the query against the schema (docs/design.md §5.1d).
    pub(super) fn resolve(query: &McapQuery, schema: &Schema) -> Result<Self, IngestError> {
        let period = seconds("period", query.period, 0.1)?;
        let gap = seconds("gap", query.gap, 5.0 * period)?;
        if gap < period {
            return Err(mapping_error(
                "gap",
                format!("{gap} s is shorter than the period ({period} s)"),
            ));
        }
        let reorder = match query.reorder {
            Some(0.0) => 0.0,
            r => seconds("reorder", r, 1.0)?,
        };
        let tolerance = query.tolerance.unwrap_or(0.05);
        if !(tolerance.is_finite() && tolerance >= 0.0) {
            return Err(mapping_error(
                "tolerance",
                format!("{tolerance} is not a finite distance ≥ 0"),
            ));
        }
        let state: Vec<PoseField> = match &query.state {
            Some(list) => {
                let names: Vec<&str> = list.split(',').collect();
                if names.len() != schema.state.len() {
                    return Err(mapping_error(
                        "state",
                        format!(
                            "{} fields for {} state dimensions",
                            names.len(),
                            schema.state.len()
                        ),
                    ));
                }
                names
                    .iter()
                    .map(|n| {
                        PoseField::parse(n).ok_or_else(|| {
                            mapping_error(
                                "state",
                                format!("`{n}` is not a pose field (one of {POSE_NAMES})"),
                            )
                        })
                    })
                    .collect::<Result<_, _>>()?
            }
            None => schema
                .state
                .iter()
                .map(|d| {
                    PoseField::parse(&d.name).ok_or_else(|| {
                        mapping_error(
                            "state",
                            format!(
                                "state dimension `{}` is not named after a pose field; \
                                 give `state` with one of {POSE_NAMES} per dimension",
                                d.name
                            ),
                        )
                    })
                })
                .collect::<Result<_, _>>()?,
        };
        let params = schema.action_params.len();
        let command: Vec<usize> = match &query.command {
            Some(list) => {
                let names: Vec<&str> = list.split(',').collect();
                if names.len() != params {
                    return Err(mapping_error(
                        "command",
                        format!("{} fields for {params} action parameters", names.len()),
                    ));
                }
                names
                    .iter()
                    .map(|n| {
                        twist_field(n).ok_or_else(|| {
                            mapping_error(
                                "command",
                                format!("`{n}` is not a twist field (one of {TWIST_NAMES})"),
                            )
                        })
                    })
                    .collect::<Result<_, _>>()?
            }
            None => schema
                .action_params
                .iter()
                .map(|p| {
                    twist_field(p).ok_or_else(|| {
                        mapping_error(
                            "command",
                            format!(
                                "action parameter `{p}` is not named after a twist field; \
                                 give `command` with one of {TWIST_NAMES} per parameter"
                            ),
                        )
                    })
                })
                .collect::<Result<_, _>>()?,
        };
        if command.is_empty() {
            return Err(mapping_error(
                "command",
                "the schema has no action parameters, so commands cannot be matched to actions",
            ));
        }
        let feature: Vec<f64> = match &query.feature {
            Some(list) if !list.trim().is_empty() => list
                .split(',')
                .map(|v| {
                    v.trim()
                        .parse::<f64>()
                        .ok()
                        .filter(|x| x.is_finite())
                        .ok_or_else(|| {
                            mapping_error("feature", format!("`{v}` is not a finite number"))
                        })
                })
                .collect::<Result<_, _>>()?,
            _ => Vec::new(),
        };
        // Every feature, or the logged ones alone when the map derives the rest (§2.2).
        if feature.len() != schema.features.len() && feature.len() != schema.logged_feature_dim() {
            return Err(mapping_error(
                "feature",
                format!(
                    "{} values for {} features ({}); an MCAP file carries no features, so give them",
                    feature.len(),
                    schema.features.len(),
                    schema
                        .features
                        .iter()
                        .map(|f| f.name.as_str())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        let episode = query.episode.clone().unwrap_or_else(|| "mcap".to_owned());
        if episode.is_empty() || episode.len() > 200 {
            return Err(mapping_error("episode", "must be 1 to 200 bytes"));
        }
        let pose_topic = query.pose_topic.clone().unwrap_or_else(|| "/odom".into());
        let command_topic = query
            .command_topic
            .clone()
            .unwrap_or_else(|| "/cmd_vel".into());
        if let Some(t) = &query.terminal_topic {
            if *t == pose_topic || *t == command_topic {
                return Err(mapping_error(
                    "terminal_topic",
                    format!("`{t}` is already the pose or the command topic"),
                ));
            }
        }
        Ok(Self {
            pose_topic,
            command_topic,
            period_ns: nanos(period),
            gap_ns: nanos(gap),
            tolerance,
            reorder_ns: nanos(reorder),
            state,
            command,
            feature,
            episode,
            terminal_topic: query.terminal_topic.clone(),
        })
    }

    /// The mapping in one canonical line, hashed with the body for idempotent replays: the
    /// same bytes read with another mapping are another upload.
    pub(super) fn canonical(&self) -> String {
        format!("{self:?}")
    }
}

/// What an MCAP import read and what it left out (docs/design.md §5.1d).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
pub struct McapImportReport {
    /// Messages in the file, on any topic.
    pub messages: u64,
    /// Messages on the pose topic.
    pub pose_messages: u64,
    /// Messages on the command topic.
    pub command_messages: u64,
    /// Control ticks at which a state was sampled.
    pub ticks: u64,
    /// Episodes (the file's, split at pose gaps longer than `gap`).
    pub episodes: u64,
    /// Ticks whose command was farther than `tolerance` from every action: not stored.
    pub beyond_tolerance: u64,
    /// Ticks with no command, or one older than `gap`: not stored.
    pub without_command: u64,
    /// The largest distance from a stored row's command to its action.
    pub max_command_distance: f64,
    /// Messages on the terminal topic.
    #[serde(default)]
    pub terminal_messages: u64,
    /// Terminals no stored transition arrives at (its tick had no row): not stored, though
    /// the episode still ends there.
    #[serde(default)]
    pub unattached_terminals: u64,
}

/// The message types read, by their ROS 2 names.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Odometry,
    PoseStamped,
    Twist,
    TwistStamped,
    Terminal,
    Ignored,
}

/// `nav_msgs/Odometry` (the older spelling) and `nav_msgs/msg/Odometry` name the same type.
fn role_of(name: &str) -> Option<Role> {
    Some(match name {
        "nav_msgs/msg/Odometry" | "nav_msgs/Odometry" => Role::Odometry,
        "geometry_msgs/msg/PoseStamped" | "geometry_msgs/PoseStamped" => Role::PoseStamped,
        "geometry_msgs/msg/Twist" | "geometry_msgs/Twist" => Role::Twist,
        "geometry_msgs/msg/TwistStamped" | "geometry_msgs/TwistStamped" => Role::TwistStamped,
        "std_msgs/msg/String" | "std_msgs/String" => Role::Terminal,
        _ => return None,
    })
}

/// Roll, pitch and yaw (Z-Y-X Tait–Bryan angles) of a unit quaternion.
fn euler(q: Quaternion) -> [f64; 3] {
    let Quaternion { x, y, z, w } = q;
    let roll = (2.0 * (w * x + y * z)).atan2(1.0 - 2.0 * (x * x + y * y));
    let pitch = (2.0 * (w * y - z * x)).clamp(-1.0, 1.0).asin();
    let yaw = (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z));
    [roll, pitch, yaw]
}

fn pose_values(pose: &Pose, twist: Option<&Twist>) -> [f64; POSE_FIELDS] {
    let [roll, pitch, yaw] = euler(pose.orientation);
    let p = pose.position;
    let (l, a) = match twist {
        Some(t) => (t.linear, t.angular),
        None => {
            let zero = Vector3 {
                x: 0.0,
                y: 0.0,
                z: 0.0,
            };
            (zero, zero)
        }
    };
    [
        p.x, p.y, p.z, roll, pitch, yaw, l.x, l.y, l.z, a.x, a.y, a.z,
    ]
}

fn twist_values(t: &Twist) -> [f64; 6] {
    [
        t.linear.x,
        t.linear.y,
        t.linear.z,
        t.angular.x,
        t.angular.y,
        t.angular.z,
    ]
}

/// A decoded message, waiting in the reorder buffer.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Sample {
    Pose([f64; POSE_FIELDS]),
    Command([f64; 6]),
    Terminal(Terminal),
}

/// Ordered by log time, then by arrival, so equal times keep the file's order.
#[derive(Debug)]
struct Pending {
    time: u64,
    arrival: u64,
    sample: Sample,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.time, self.arrival) == (other.time, other.arrival)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.time, self.arrival).cmp(&(other.time, other.arrival))
    }
}

/// Turns time-ordered pose and command samples into transitions at the control ticks.
struct Resampler<'s> {
    schema: &'s Schema,
    map: McapMapping,
    /// The last pose at or before the next tick.
    last_pose: Option<(u64, [f64; POSE_FIELDS])>,
    /// Commands from the one in effect at the next tick on, oldest first.
    commands: VecDeque<(u64, [f64; 6])>,
    next_tick: u64,
    episode: u64,
    step: i64,
    /// The previous tick's state and action (None: no action stored for it).
    previous: Option<(Vec<f64>, Option<usize>)>,
    /// A terminal waiting for the first tick at or after its time.
    terminal: Option<(u64, Terminal)>,
    /// A terminal ended the episode: the next pose starts a new one.
    ended: bool,
    out: VecDeque<Transition>,
    report: McapImportReport,
}

fn wrap_angle(a: f64) -> f64 {
    let r = (a + PI).rem_euclid(2.0 * PI) - PI;
    if r <= -PI {
        r + 2.0 * PI
    } else {
        r
    }
}

impl<'s> Resampler<'s> {
    fn new(schema: &'s Schema, map: McapMapping) -> Self {
        Self {
            schema,
            map,
            last_pose: None,
            commands: VecDeque::new(),
            next_tick: 0,
            episode: 0,
            step: 0,
            previous: None,
            terminal: None,
            ended: false,
            out: VecDeque::new(),
            report: McapImportReport::default(),
        }
    }

    fn push(&mut self, time: u64, sample: Sample) {
        match sample {
            Sample::Command(c) => self.commands.push_back((time, c)),
            Sample::Pose(p) => self.pose(time, p),
            Sample::Terminal(t) => {
                if self.terminal.replace((time, t)).is_some() {
                    // Two ends before one tick: the first had no transition to mark.
                    self.report.unattached_terminals += 1;
                }
            }
        }
    }

    fn pose(&mut self, time: u64, values: [f64; POSE_FIELDS]) {
        let before = match self.last_pose {
            Some((t0, v0)) if !self.ended && time - t0 <= self.map.gap_ns => (t0, v0),
            _ => {
                // The first pose, or the first after a gap: a new episode starts here.
                self.episode += 1;
                self.report.episodes += 1;
                self.step = 0;
                self.previous = None;
                self.ended = false;
                self.next_tick = time;
                (time, values)
            }
        };
        while self.next_tick <= time {
            let tick = self.next_tick;
            let state = self.interpolate(before, (time, values), tick);
            self.tick(tick, state);
            self.next_tick += self.map.period_ns;
            if self.ended {
                break;
            }
        }
        self.last_pose = Some((time, values));
    }

    fn interpolate(
        &self,
        (t0, v0): (u64, [f64; POSE_FIELDS]),
        (t1, v1): (u64, [f64; POSE_FIELDS]),
        tick: u64,
    ) -> Vec<f64> {
        let w = if t1 > t0 {
            (tick - t0) as f64 / (t1 - t0) as f64
        } else {
            0.0
        };
        self.map
            .state
            .iter()
            .map(|f| {
                let (a, b) = (v0[f.index()], v1[f.index()]);
                if f.is_angle() {
                    // Along the shorter arc, so a heading crossing ±π does not sweep round.
                    wrap_angle(a + w * wrap_angle(b - a))
                } else {
                    a + w * (b - a)
                }
            })
            .collect()
    }

    /// The command in effect at `tick` (the latest at or before it), dropping older ones.
    fn command_at(&mut self, tick: u64) -> Option<[f64; 6]> {
        while self.commands.len() > 1 && self.commands[1].0 <= tick {
            self.commands.pop_front();
        }
        match self.commands.front() {
            Some(&(t, c)) if t <= tick && tick - t <= self.map.gap_ns => Some(c),
            _ => None,
        }
    }

    fn tick(&mut self, tick: u64, state: Vec<f64>) {
        self.report.ticks += 1;
        let action = match self.command_at(tick) {
            None => {
                self.report.without_command += 1;
                None
            }
            Some(c) => {
                let (best, distance) = self.nearest_action(&c);
                if distance > self.map.tolerance {
                    self.report.beyond_tolerance += 1;
                    None
                } else {
                    self.report.max_command_distance =
                        self.report.max_command_distance.max(distance);
                    Some(best)
                }
            }
        };
        let terminal = match self.terminal {
            Some((time, t)) if time <= tick => {
                self.terminal = None;
                self.ended = true;
                Some(t)
            }
            _ => None,
        };
        let stored = matches!(self.previous, Some((_, Some(_))));
        if terminal.is_some() && !stored {
            self.report.unattached_terminals += 1;
        }
        if let Some((before, Some(a))) = self.previous.take() {
            self.out.push_back(Transition {
                episode: format!("{}-{}", self.map.episode, self.episode),
                t: self.step - 1,
                state: before,
                feature: self.map.feature.clone(),
                action: a,
                next_state: state.clone(),
                propensity: None,
                reward: None,
                terminal,
            });
        }
        self.previous = Some((state, action));
        self.step += 1;
    }

    fn nearest_action(&self, command: &[f64; 6]) -> (usize, f64) {
        let mut best = (0, f64::INFINITY);
        for (i, a) in self.schema.actions.iter().enumerate() {
            let d2: f64 = self
                .map
                .command
                .iter()
                .zip(&a.params)
                .map(|(&field, &p)| (command[field] - p).powi(2))
                .sum();
            if d2 < best.1 {
                best = (i, d2);
            }
        }
        (best.0, best.1.sqrt())
    }
}

/// Reads an MCAP body fed in pieces and yields its transitions (docs/design.md §5.1d).
pub(super) struct McapDecoder<'s> {
    reader: MessageReader,
    /// Body bytes received but not yet handed to the reader.
    input: Vec<u8>,
    input_at: usize,
    ended: bool,
    finished: bool,
    roles: HashMap<u16, Role>,
    /// Topic → message type, for the error that names what the file does hold.
    topics: BTreeMap<String, String>,
    reorder: BinaryHeap<Reverse<Pending>>,
    latest: u64,
    /// Samples at or before this time have left the reorder buffer.
    released: Option<u64>,
    resampler: Resampler<'s>,
    /// Transitions handed out, for row numbers in the optional-column check.
    pub(super) rows: usize,
}

impl<'s> McapDecoder<'s> {
    pub(super) fn new(schema: &'s Schema, map: McapMapping) -> Self {
        let options = LinearReaderOptions::default()
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(MAX_MCAP_RECORD);
        Self {
            reader: MessageReader::new_with_options(options),
            input: Vec::new(),
            input_at: 0,
            ended: false,
            finished: false,
            roles: HashMap::new(),
            topics: BTreeMap::new(),
            reorder: BinaryHeap::new(),
            latest: 0,
            released: None,
            resampler: Resampler::new(schema, map),
            rows: 0,
        }
    }

    /// What was read and left out; complete once `next_transition` has returned `None` after
    /// `end`.
    pub(super) fn report(&self) -> McapImportReport {
        self.resampler.report.clone()
    }

    /// The mapping in one canonical line (see [`McapMapping::canonical`]).
    pub(super) fn mapping_line(&self) -> String {
        self.resampler.map.canonical()
    }

    pub(super) fn feed(&mut self, bytes: &[u8]) {
        if self.input_at == self.input.len() {
            self.input.clear();
            self.input_at = 0;
        }
        self.input.extend_from_slice(bytes);
    }

    pub(super) fn end(&mut self) {
        self.ended = true;
    }

    /// The next transition; `None` when more body is needed (or, after `end`, at the end).
    pub(super) fn next_transition(&mut self) -> Result<Option<Transition>, IngestError> {
        loop {
            if let Some(t) = self.resampler.out.pop_front() {
                self.rows += 1;
                return Ok(Some(t));
            }
            if self.finished {
                return Ok(None);
            }
            match self.reader.next_event() {
                None => {
                    self.finish()?;
                }
                Some(Err(e)) => return Err(invalid(format!("the MCAP container: {e}"))),
                Some(Ok(MessageReadEvent::ReadRequest(want))) => {
                    let have = self.input.len() - self.input_at;
                    if have == 0 {
                        if !self.ended {
                            return Ok(None);
                        }
                        self.reader.notify_read(0);
                        continue;
                    }
                    let n = want.max(1).min(have);
                    let slice = &self.input[self.input_at..self.input_at + n];
                    self.reader.insert(n).copy_from_slice(slice);
                    self.reader.notify_read(n);
                    self.input_at += n;
                }
                Some(Ok(MessageReadEvent::Message(message))) => self.message(&message)?,
            }
        }
    }

    fn message(&mut self, m: &mcap::Message<'static>) -> Result<(), IngestError> {
        let report = &mut self.resampler.report;
        report.messages += 1;
        let index = report.messages;
        let role = match self.roles.get(&m.channel.id) {
            Some(r) => *r,
            None => {
                let r = self.channel_role(&m.channel)?;
                self.roles.insert(m.channel.id, r);
                r
            }
        };
        let topic = &m.channel.topic;
        let bad = |e: String| invalid(format!("message {index} on `{topic}`: {e}"));
        let sample = match role {
            Role::Ignored => return Ok(()),
            Role::Odometry => {
                let o: Odometry = decode_cdr(&m.data).map_err(bad)?;
                Sample::Pose(pose_values(&o.pose, Some(&o.twist)))
            }
            Role::PoseStamped => {
                let p: PoseStamped = decode_cdr(&m.data).map_err(bad)?;
                Sample::Pose(pose_values(&p.pose, None))
            }
            Role::Twist => {
                let t: Twist = decode_cdr(&m.data).map_err(bad)?;
                Sample::Command(twist_values(&t))
            }
            Role::TwistStamped => {
                let t: TwistStamped = decode_cdr(&m.data).map_err(bad)?;
                Sample::Command(twist_values(&t.twist))
            }
            Role::Terminal => {
                let t: StdString = decode_cdr(&m.data).map_err(bad)?;
                Sample::Terminal(Terminal::parse(&t.data).ok_or_else(|| {
                    bad(format!(
                        "unknown terminal `{}` (expected `failure` or `goal`)",
                        t.data
                    ))
                })?)
            }
        };
        let values: &[f64] = match &sample {
            Sample::Pose(v) => v,
            Sample::Command(v) => v,
            Sample::Terminal(_) => &[],
        };
        if let Some(v) = values.iter().find(|v| !v.is_finite()) {
            return Err(bad(format!("a value is not finite ({v})")));
        }
        match sample {
            Sample::Pose(_) => self.resampler.report.pose_messages += 1,
            Sample::Command(_) => self.resampler.report.command_messages += 1,
            Sample::Terminal(_) => self.resampler.report.terminal_messages += 1,
        }
        let time = m.log_time;
        if let Some(r) = self.released {
            if time < r {
                return Err(invalid(format!(
                    "message {index} on `{topic}` (log time {time} ns) arrived after messages \
                     {:.3} s later than it, beyond the reorder window of {:.3} s; raise `reorder`",
                    (self.latest - time) as f64 / 1e9,
                    self.resampler.map.reorder_ns as f64 / 1e9,
                )));
            }
        }
        self.latest = self.latest.max(time);
        self.reorder.push(Reverse(Pending {
            time,
            arrival: index,
            sample,
        }));
        self.release(false);
        Ok(())
    }

    /// Hand the resampler every sample that no later message can precede (all, at the end).
    fn release(&mut self, all: bool) {
        let horizon = self.latest.saturating_sub(self.resampler.map.reorder_ns);
        while let Some(Reverse(top)) = self.reorder.peek() {
            if !all && top.time > horizon {
                break;
            }
            let Some(Reverse(p)) = self.reorder.pop() else {
                break;
            };
            self.released = Some(p.time);
            self.resampler.push(p.time, p.sample);
        }
    }

    fn channel_role(&mut self, channel: &mcap::Channel<'static>) -> Result<Role, IngestError> {
        let type_name = channel
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default();
        self.topics.insert(channel.topic.clone(), type_name.clone());
        let map = &self.resampler.map;
        let wanted = if channel.topic == map.pose_topic {
            "pose"
        } else if channel.topic == map.command_topic {
            "command"
        } else if map.terminal_topic.as_ref() == Some(&channel.topic) {
            "terminal"
        } else {
            return Ok(Role::Ignored);
        };
        if channel.message_encoding != "cdr" {
            return Err(invalid(format!(
                "topic `{}` is encoded as `{}`; only ROS 2 CDR is read",
                channel.topic, channel.message_encoding
            )));
        }
        let role = role_of(&type_name);
        let fits = match (wanted, role) {
            ("pose", Some(Role::Odometry)) => true,
            ("pose", Some(Role::PoseStamped)) => {
                if let Some(f) = map.state.iter().find(|f| f.is_velocity()) {
                    return Err(mapping_error(
                        "state",
                        format!(
                            "{f:?} needs a velocity, which geometry_msgs/msg/PoseStamped on `{}` \
                             does not carry (nav_msgs/msg/Odometry does)",
                            channel.topic
                        ),
                    ));
                }
                true
            }
            ("command", Some(Role::Twist | Role::TwistStamped)) => true,
            ("terminal", Some(Role::Terminal)) => true,
            _ => false,
        };
        if !fits {
            let expected = match wanted {
                "pose" => "nav_msgs/msg/Odometry or geometry_msgs/msg/PoseStamped",
                "command" => "geometry_msgs/msg/Twist or geometry_msgs/msg/TwistStamped",
                _ => "std_msgs/msg/String",
            };
            return Err(invalid(format!(
                "the {wanted} topic `{}` carries `{type_name}`, not {expected}",
                channel.topic
            )));
        }
        role.ok_or_else(|| invalid(format!("topic `{}` has no message type", channel.topic)))
    }

    fn finish(&mut self) -> Result<(), IngestError> {
        self.release(true);
        self.finished = true;
        if self.resampler.terminal.take().is_some() {
            self.resampler.report.unattached_terminals += 1;
        }
        let map = &self.resampler.map;
        let report = &self.resampler.report;
        let listed = || {
            if self.topics.is_empty() {
                "none".to_owned()
            } else {
                self.topics
                    .iter()
                    .map(|(t, ty)| format!("`{t}` ({ty})"))
                    .collect::<Vec<_>>()
                    .join(", ")
            }
        };
        for (count, topic, which) in [
            (report.pose_messages, &map.pose_topic, "pose_topic"),
            (report.command_messages, &map.command_topic, "command_topic"),
        ] {
            if count == 0 {
                return Err(mapping_error(
                    which,
                    format!(
                        "the file has no messages on `{topic}`; its topics are {}",
                        listed()
                    ),
                ));
            }
        }
        Ok(())
    }
}

fn invalid(detail: String) -> IngestError {
    IngestError::File {
        format: "MCAP",
        detail,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn euler_angles_of_known_rotations() {
        let half = std::f64::consts::FRAC_PI_4;
        // 90° about z.
        let q = Quaternion {
            x: 0.0,
            y: 0.0,
            z: half.sin(),
            w: half.cos(),
        };
        let [r, p, y] = euler(q);
        assert!(r.abs() < 1e-12 && p.abs() < 1e-12 && (y - PI / 2.0).abs() < 1e-12);
        // 30° about y.
        let a = PI / 12.0;
        let q = Quaternion {
            x: 0.0,
            y: a.sin(),
            z: 0.0,
            w: a.cos(),
        };
        let [r, p, y] = euler(q);
        assert!(r.abs() < 1e-12 && (p - PI / 6.0).abs() < 1e-12 && y.abs() < 1e-12);
    }

    #[test]
    fn angles_wrap_into_the_half_open_circle() {
        assert!((wrap_angle(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((wrap_angle(-PI) - PI).abs() < 1e-12);
        assert!((wrap_angle(0.25) - 0.25).abs() < 1e-15);
    }

    #[test]
    fn cdr_round_trip_of_an_odometry_message() {
        use crate::ingest::ros2::{encode_cdr, Header, Time};
        let odom = Odometry {
            header: Header {
                stamp: Time { sec: 3, nanosec: 7 },
                frame_id: "odom".into(),
            },
            child_frame_id: "base_link".into(),
            pose: Pose {
                position: Vector3 {
                    x: 1.5,
                    y: -2.0,
                    z: 0.0,
                },
                orientation: Quaternion {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    w: 1.0,
                },
            },
            pose_covariance: [[0.5; 6]; 6],
            twist: Twist {
                linear: Vector3 {
                    x: 0.3,
                    y: 0.0,
                    z: 0.0,
                },
                angular: Vector3 {
                    x: 0.0,
                    y: 0.0,
                    z: -0.2,
                },
            },
            twist_covariance: [[0.25; 6]; 6],
        };
        let bytes = encode_cdr(&odom).unwrap();
        let back: Odometry = decode_cdr(&bytes).unwrap();
        assert_eq!(back.child_frame_id, "base_link");
        assert_eq!(back.header.frame_id, "odom");
        assert_eq!(pose_values(&back.pose, Some(&back.twist))[..2], [1.5, -2.0]);
        assert_eq!(back.twist.angular.z, -0.2);
        assert_eq!(back.twist_covariance[5][5], 0.25);
    }
}
