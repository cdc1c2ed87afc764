//! What the live view sends for each sample: the sample itself (CDR with its ros2msg schema,
//! as in the MCAP files), the Foxglove views the logger writes (poses in `odom`, the
//! transforms, daemon events as log lines), the estimates' errors against the simulator's
//! truth, and the 3D scene. Pure: fed samples and times, it hands bytes to an [`Emit`].

use crate::scene::{self, Track, Trajectory};
use reckon_ipc_types::layout::from_bytes;
use reckon_ipc_types::{Compass, DaemonEvent, Pose, SampleHeader, SimTruth, Topic, registry};
use reckon_logger::cdr::{self, CDR_HEADER, CdrWriter};
use reckon_logger::truth::ErrorTracker;

/// An outgoing channel besides the registry topics.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// `/odometry/fused/pose` (`foxglove_msgs/msg/PoseInFrame`).
    FusedPose,
    /// `/odometry/dead_reckoning/pose`.
    DeadReckoningPose,
    /// `/tf` (`foxglove_msgs/msg/FrameTransform`): `odom → base_link` and
    /// `odom → base_link_dead_reckoning`.
    Transforms,
    /// `/daemon/events/log` (`foxglove_msgs/msg/Log`).
    Log,
    /// `/odometry/heading_error` (`reckon_msgs/msg/HeadingError`).
    HeadingError,
}

impl View {
    /// Every view.
    pub const ALL: [View; 5] = [
        View::FusedPose,
        View::DeadReckoningPose,
        View::Transforms,
        View::Log,
        View::HeadingError,
    ];

    /// Topic name, as in the MCAP files.
    pub fn topic(self) -> &'static str {
        match self {
            View::FusedPose => "/odometry/fused/pose",
            View::DeadReckoningPose => "/odometry/dead_reckoning/pose",
            View::Transforms => "/tf",
            View::Log => "/daemon/events/log",
            View::HeadingError => "/odometry/heading_error",
        }
    }

    /// (schema name, ros2msg text).
    pub fn schema(self) -> (&'static str, String) {
        match self {
            View::FusedPose | View::DeadReckoningPose => {
                ("foxglove_msgs/msg/PoseInFrame", cdr::pose_in_frame_schema())
            }
            View::Transforms => (
                "foxglove_msgs/msg/FrameTransform",
                cdr::frame_transform_schema(),
            ),
            View::Log => ("foxglove_msgs/msg/Log", cdr::log_schema()),
            View::HeadingError => ("reckon_msgs/msg/HeadingError", cdr::heading_error_schema()),
        }
    }
}

/// Where the views' messages go (the server's channels; a vector in tests).
pub trait Emit {
    /// A registry sample of `topic`: CDR (encapsulation header + the sample's bytes).
    fn sample(&mut self, topic: &'static Topic, log_time_ns: u64, cdr: &[u8]);
    /// A message of a view, CDR-encoded.
    fn view(&mut self, view: View, log_time_ns: u64, cdr: &[u8]);
    /// A scene update.
    fn scene(&mut self, log_time_ns: u64, update: &foxglove::schemas::SceneUpdate);
}

/// How the views are paced and drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewOptions {
    /// Robot body and compass arrow, this far apart [ns].
    pub scene_period_ns: u64,
    /// Trajectories, this far apart [ns].
    pub trajectory_period_ns: u64,
    /// A trajectory point after this distance [m].
    pub trajectory_spacing_m: f64,
    /// Points per trajectory.
    pub trajectory_max_points: usize,
}

/// The state behind the views.
#[derive(Debug)]
pub struct Views {
    options: ViewOptions,
    cdr: CdrWriter,
    sample: Vec<u8>,
    trajectories: [Trajectory; 3],
    errors: ErrorTracker,
    last_fused: Option<Pose>,
    last_compass: Option<(u64, f64)>,
    next_scene_ns: u64,
    next_trajectories_ns: u64,
}

impl Views {
    /// Views with nothing seen yet.
    pub fn new(options: ViewOptions) -> Self {
        let track = || Trajectory::new(options.trajectory_spacing_m, options.trajectory_max_points);
        Self {
            options,
            cdr: CdrWriter::default(),
            sample: Vec::with_capacity(2048),
            trajectories: [track(), track(), track()],
            errors: ErrorTracker::default(),
            last_fused: None,
            last_compass: None,
            next_scene_ns: 0,
            next_trajectories_ns: 0,
        }
    }

    fn trajectory(&mut self, track: Track) -> &mut Trajectory {
        &mut self.trajectories[track as usize]
    }

    /// One sample of `topic` (`bytes` are the sample's bytes), forwarded if `forward` (the
    /// topic's rate limit let it through); the views follow every sample either way.
    pub fn on_sample(
        &mut self,
        topic: &'static Topic,
        bytes: &[u8],
        header: &SampleHeader,
        forward: bool,
        out: &mut impl Emit,
    ) {
        let log_time_ns = header.published_ns;
        if forward {
            self.sample.clear();
            self.sample.extend_from_slice(&CDR_HEADER);
            self.sample.extend_from_slice(bytes);
            out.sample(topic, log_time_ns, &self.sample);
        }
        if topic == registry::FUSED_POSE || topic == registry::DEAD_RECKONING {
            let Some(pose) = from_bytes::<Pose>(bytes) else {
                return;
            };
            let fused = topic == registry::FUSED_POSE;
            let stamp_ns = header.acquired_ns;
            let (view, child, track) = if fused {
                (View::FusedPose, scene::BASE_FRAME, Track::Fused)
            } else {
                (
                    View::DeadReckoningPose,
                    "base_link_dead_reckoning",
                    Track::DeadReckoning,
                )
            };
            // A restarted stack starts again at the origin with sequence 1.
            if header.sequence == 1 {
                self.trajectory(track).clear();
            }
            self.trajectory(track).push(pose.x_m, pose.y_m);
            cdr::pose_in_frame(&mut self.cdr, stamp_ns, pose.x_m, pose.y_m, pose.yaw_rad);
            out.view(view, log_time_ns, &self.cdr.bytes);
            cdr::frame_transform(
                &mut self.cdr,
                stamp_ns,
                child,
                pose.x_m,
                pose.y_m,
                pose.yaw_rad,
            );
            out.view(View::Transforms, log_time_ns, &self.cdr.bytes);
            if fused {
                self.last_fused = Some(pose);
                self.errors.fused(&pose, log_time_ns);
            } else {
                self.errors.dead_reckoning(&pose);
            }
        } else if topic == registry::SIM_TRUTH {
            let Some(truth) = from_bytes::<SimTruth>(bytes) else {
                return;
            };
            self.trajectory(Track::Truth).push(truth.x_m, truth.y_m);
            self.errors.truth(header, &truth);
        } else if topic == registry::COMPASS_HEADING {
            if let Some(compass) = from_bytes::<Compass>(bytes)
                && compass.valid != 0
                && compass.yaw_rad.is_finite()
            {
                self.last_compass = Some((header.acquired_ns, compass.yaw_rad));
            }
        } else if topic == registry::DAEMON_EVENTS
            && let Some(event) = from_bytes::<DaemonEvent>(bytes)
        {
            cdr::daemon_event_log(&mut self.cdr, log_time_ns, &event);
            out.view(View::Log, log_time_ns, &self.cdr.bytes);
        }
    }

    /// A log line of the live view itself (e.g. a refused command).
    pub fn log(&mut self, now_ns: u64, level: u8, message: &str, out: &mut impl Emit) {
        cdr::log(&mut self.cdr, now_ns, level, message, "reckon-foxglove");
        out.view(View::Log, now_ns, &self.cdr.bytes);
    }

    /// Called after each batch of samples: errors against the truth (see
    /// [`ErrorTracker::resolve`]), and the scene when due.
    pub fn tick(&mut self, now_ns: u64, out: &mut impl Emit) {
        let cdr = &mut self.cdr;
        self.errors.resolve(|stamp_ns, published_ns, errors| {
            cdr::heading_error(cdr, stamp_ns, errors);
            out.view(View::HeadingError, published_ns, &cdr.bytes);
        });
        if now_ns >= self.next_scene_ns {
            self.next_scene_ns = now_ns + self.options.scene_period_ns;
            let mut entities = vec![scene::robot_entity(now_ns)];
            if let (Some((compass_ns, yaw_rad)), Some(pose)) = (self.last_compass, self.last_fused)
                && now_ns.saturating_sub(compass_ns) < 1_000_000_000
            {
                entities.push(scene::compass_entity(now_ns, pose.x_m, pose.y_m, yaw_rad));
            }
            if now_ns >= self.next_trajectories_ns {
                self.next_trajectories_ns = now_ns + self.options.trajectory_period_ns;
                for track in Track::ALL {
                    if self.trajectories[track as usize].take_changed() {
                        entities.push(scene::trajectory_entity(
                            now_ns,
                            track,
                            &self.trajectories[track as usize],
                        ));
                    }
                }
            }
            out.scene(now_ns, &scene::update(entities));
        }
    }

    /// Sends every trajectory at the next scene (a client subscribed to the scene).
    pub fn resend_trajectories(&mut self) {
        for trajectory in &mut self.trajectories {
            if !trajectory.points().is_empty() {
                trajectory.mark_changed();
            }
        }
        self.next_trajectories_ns = 0;
        self.next_scene_ns = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use reckon_ipc_types::layout::as_bytes;

    #[derive(Default)]
    struct Recorded {
        samples: Vec<(&'static str, u64, Vec<u8>)>,
        views: Vec<(View, u64, Vec<u8>)>,
        scenes: Vec<foxglove::schemas::SceneUpdate>,
    }

    impl Emit for Recorded {
        fn sample(&mut self, topic: &'static Topic, log_time_ns: u64, cdr: &[u8]) {
            self.samples.push((topic.name, log_time_ns, cdr.to_vec()));
        }
        fn view(&mut self, view: View, log_time_ns: u64, cdr: &[u8]) {
            self.views.push((view, log_time_ns, cdr.to_vec()));
        }
        fn scene(&mut self, _: u64, update: &foxglove::schemas::SceneUpdate) {
            self.scenes.push(update.clone());
        }
    }

    fn options() -> ViewOptions {
        ViewOptions {
            scene_period_ns: 100_000_000,
            trajectory_period_ns: 1_000_000_000,
            trajectory_spacing_m: 0.01,
            trajectory_max_points: 100,
        }
    }

    fn header(sequence: u64, acquired_ns: u64) -> SampleHeader {
        SampleHeader {
            sequence,
            acquired_ns,
            published_ns: acquired_ns + 1000,
        }
    }

    fn pose(sequence: u64, at_ns: u64, x_m: f64, yaw_rad: f64) -> Pose {
        Pose {
            header: header(sequence, at_ns),
            x_m,
            yaw_rad,
            ..Pose::default()
        }
    }

    fn truth(sequence: u64, at_ns: u64, x_m: f64, yaw_rad: f64) -> SimTruth {
        SimTruth {
            header: header(sequence, at_ns),
            x_m,
            yaw_rad,
            ..SimTruth::default()
        }
    }

    fn feed<T: reckon_ipc_types::Sample>(
        views: &mut Views,
        topic: &'static Topic,
        sample: &T,
        out: &mut Recorded,
    ) {
        views.on_sample(topic, as_bytes(sample), sample.header(), true, out);
    }

    fn f64_at(bytes: &[u8], offset: usize) -> f64 {
        f64::from_le_bytes(bytes[offset..offset + 8].try_into().unwrap())
    }

    #[test]
    fn a_sample_goes_out_as_its_cdr_bytes() {
        let mut views = Views::new(options());
        let mut out = Recorded::default();
        let sample = pose(3, 10, 1.0, 0.5);
        feed(&mut views, registry::FUSED_POSE, &sample, &mut out);
        let (name, log_time, bytes) = &out.samples[0];
        assert_eq!((*name, *log_time), ("odometry/fused", 1010));
        assert_eq!(&bytes[..4], &CDR_HEADER);
        assert_eq!(&bytes[4..], as_bytes(&sample));
        let kinds: Vec<View> = out.views.iter().map(|v| v.0).collect();
        assert_eq!(kinds, vec![View::FusedPose, View::Transforms]);
        // Not forwarded (rate limit): the views still follow.
        views.on_sample(
            registry::FUSED_POSE,
            as_bytes(&sample),
            &sample.header,
            false,
            &mut out,
        );
        assert_eq!(out.samples.len(), 1);
        assert_eq!(out.views.len(), 4);
    }

    #[test]
    fn errors_against_the_truth_are_interpolated_at_the_estimates_instant() {
        let mut views = Views::new(options());
        let mut out = Recorded::default();
        // Truth at 0 and 20 ms: yaw 0 → 0.2 rad, x 0 → 2 m.
        feed(
            &mut views,
            registry::SIM_TRUTH,
            &truth(1, 0, 0.0, 0.0),
            &mut out,
        );
        let dead = pose(2, 10_000_000, 1.5, 0.1);
        feed(&mut views, registry::DEAD_RECKONING, &dead, &mut out);
        let fused = pose(2, 10_000_000, 1.0, 0.15);
        feed(&mut views, registry::FUSED_POSE, &fused, &mut out);
        views.tick(1, &mut out);
        assert!(
            out.views.iter().all(|v| v.0 != View::HeadingError),
            "waits for the truth of its instant"
        );
        feed(
            &mut views,
            registry::SIM_TRUTH,
            &truth(2, 20_000_000, 2.0, 0.2),
            &mut out,
        );
        views.tick(2, &mut out);
        let (_, _, bytes) = out
            .views
            .iter()
            .find(|v| v.0 == View::HeadingError)
            .expect("an error message");
        // Header 4, time 8: the four doubles follow at 12 (aligned to 8 in the body: 16).
        let fused_deg = f64_at(bytes, 4 + 8);
        let dead_deg = f64_at(bytes, 4 + 16);
        let fused_m = f64_at(bytes, 4 + 24);
        let dead_m = f64_at(bytes, 4 + 32);
        assert!(
            (fused_deg - 0.05f64.to_degrees()).abs() < 1e-9,
            "{fused_deg}"
        );
        assert!((dead_deg - 0.0).abs() < 1e-9, "{dead_deg}");
        assert!((fused_m - 0.0).abs() < 1e-9, "{fused_m}");
        assert!((dead_m - 0.5).abs() < 1e-9, "{dead_m}");
    }

    #[test]
    fn the_scene_has_the_robot_compass_and_trajectories() {
        let mut views = Views::new(options());
        let mut out = Recorded::default();
        for i in 1..=20u64 {
            feed(
                &mut views,
                registry::FUSED_POSE,
                &pose(i, i * 15_000_000, i as f64 * 0.05, 0.0),
                &mut out,
            );
            feed(
                &mut views,
                registry::SIM_TRUTH,
                &truth(i, i * 15_000_000, i as f64 * 0.05, 0.0),
                &mut out,
            );
        }
        let compass = Compass {
            header: header(1, 290_000_000),
            yaw_rad: 0.3,
            valid: 1,
            ..Compass::default()
        };
        feed(&mut views, registry::COMPASS_HEADING, &compass, &mut out);
        views.tick(300_000_000, &mut out);
        let ids: Vec<&str> = out.scenes[0]
            .entities
            .iter()
            .map(|e| e.id.as_str())
            .collect();
        assert_eq!(
            ids,
            vec!["robot", "compass", "trajectory/fused", "trajectory/truth"]
        );
        let fused_line = &out.scenes[0].entities[2].lines[0];
        assert_eq!(fused_line.points.len(), 20);
        // The next scene comes after the period, without unchanged trajectories.
        views.tick(350_000_000, &mut out);
        assert_eq!(out.scenes.len(), 1);
        views.tick(400_000_000, &mut out);
        assert_eq!(out.scenes[1].entities.len(), 2);
        // A new subscriber gets the trajectories again.
        views.resend_trajectories();
        views.tick(500_000_000, &mut out);
        assert_eq!(out.scenes[2].entities.len(), 4);
        // A compass gone for a second loses its arrow.
        views.tick(1_400_000_000, &mut out);
        assert_eq!(out.scenes[3].entities[0].id, "robot");
        assert!(out.scenes[3].entities.iter().all(|e| e.id != "compass"));
    }

    #[test]
    fn daemon_events_become_log_lines() {
        let mut views = Views::new(options());
        let mut out = Recorded::default();
        let event = DaemonEvent {
            header: header(1, 5),
            kind: reckon_ipc_types::event_kind::RESTARTING,
            level: reckon_ipc_types::log_level::WARNING,
            service: reckon_ipc_types::FixedText::new("odometry"),
            message: reckon_ipc_types::FixedText::new("restarted after 20 ms"),
            ..DaemonEvent::default()
        };
        feed(&mut views, registry::DAEMON_EVENTS, &event, &mut out);
        let (view, _, bytes) = out.views.last().unwrap();
        assert_eq!(*view, View::Log);
        let text = String::from_utf8_lossy(bytes);
        assert!(
            text.contains("restarted after 20 ms") && text.contains("odometry"),
            "{text}"
        );
    }

    #[test]
    fn garbage_samples_are_ignored() {
        let mut views = Views::new(options());
        let mut out = Recorded::default();
        views.on_sample(
            registry::FUSED_POSE,
            &[1, 2, 3],
            &header(1, 1),
            true,
            &mut out,
        );
        views.on_sample(registry::SIM_TRUTH, &[], &header(1, 1), false, &mut out);
        assert!(out.views.is_empty());
        let mut nan = pose(2, 3, f64::NAN, f64::NAN);
        nan.y_m = f64::INFINITY;
        feed(&mut views, registry::FUSED_POSE, &nan, &mut out);
        views.tick(0, &mut out);
        assert!(
            out.scenes[0]
                .entities
                .iter()
                .all(|e| e.lines.iter().all(|l| l.points.is_empty()))
        );
    }
}
