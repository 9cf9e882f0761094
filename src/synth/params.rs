//! Every effect size and constant of the synthetic experiment, in one serialisable struct that is
//! written into each synthetic `session.toml`, so a session says exactly how it was made.
//!
//! Defaults follow the paper (Lastrico et al. 2020) where it gives numbers: not-careful transports
//! last 1.47 s (median over subjects), careful ones clearly longer, subject 8 moves carefully even
//! with empty glasses (2.04 s), weight changes the movement only slightly.
//!
//! Where the paper gives no number (the size of the weight's effects, the variability from
//! direction and shelf slot), the defaults are calibrated to the paper's difficulty
//! (`reports/calibration.md`): on `careful synth --subjects 15 --seed 1`, a logistic regression
//! on nine summary numbers per transport (`scripts/baseline.py`, leave-one-subject-out) reaches
//! about 63 % on weight and 89 % on carefulness, and the paper's CNN-LSTM on MoCap lands near
//! its Table 3 and Table 5 numbers, where the paper's deep models reached 54–62 % and 88–95 % on
//! the real data. Before the calibration every transport of a placement took the same path and
//! the same speed profile but for the weight's effects: the baseline reached 78 % on weight and
//! the CNN-LSTM 84 %. What made weight hard is variability, not smaller weight effects: the
//! direction and slot change the movement more than weight does, subjects have their habits,
//! and no path is taken twice.
//!
//! The camera is calibrated as well: an ideal 22 Hz camera let the optical flow read weight from
//! the sharpness of the flow's speed peak (the flow CNN-LSTM at 72.5 %, the paper's 54.5 %). The
//! default camera grabs at 30 Hz and loses 27 % of its frames on the way, as real camera streams
//! that deliver about 22 frames a second do, with a 20 ms exposure and sensor noise of one grey
//! level; the frame loss is what hides the cue (`reports/calibration.md`, "The camera").

use super::timing::StreamTiming;
use crate::experiment::markers::MarkerLayout;
use serde::{Deserialize, Serialize};

/// The parameters of a synthetic experiment.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SynthParams {
    /// Median over subjects of each subject's median not-careful transport duration, in
    /// seconds, measured between the points where hand speed crosses 5 % of its peak.
    pub not_careful_median_s: f64,
    /// Spread (standard deviation) of the subjects' median not-careful durations, seconds.
    pub subject_spread_s: f64,
    /// Mean ratio of a subject's careful to not-careful median duration.
    pub careful_ratio: f64,
    /// Standard deviation of that ratio across subjects.
    pub careful_ratio_spread: f64,
    /// Log-normal spread of single transports around the subject's median.
    pub trial_spread: f64,
    /// How transport duration grows with distance: duration ∝ (distance / median distance)^this.
    pub distance_exponent: f64,
    /// The subject (1-based) who moves carefully even with empty glasses; 0 for nobody.
    pub always_careful_subject: u32,
    /// That subject's median not-careful transport duration, seconds.
    pub always_careful_median_s: f64,
    /// Where in the movement (fraction 0..1) hand speed peaks when not careful.
    pub not_careful_peak_at: f64,
    /// Where hand speed peaks when careful (earlier: a longer, gentler deceleration). With the
    /// path and lift spreads below, 0.40 puts the CNN-LSTM at the paper's 92 % on carefulness
    /// (0.43 put it at 89 %; without the spreads 0.40 gave 99 %).
    pub careful_peak_at: f64,
    /// Sharpness of the bell-shaped speed profile (2 = minimum jerk); careful adds to it.
    pub profile_order: f64,
    /// Extra profile order for careful transports (smoother starts and stops).
    pub careful_extra_order: f64,
    /// Lift height above the start surface before moving away, mm (not careful).
    pub lift_mm: f64,
    /// Lift height when careful, mm.
    pub careful_lift_mm: f64,
    /// Ratio of heavy to light transport duration (weight's small effect on timing). 1.02 (1.03
    /// before the calibration).
    pub heavy_duration_ratio: f64,
    /// Extra onset order for heavy glasses: slower acceleration at lift-off, which mostly lowers
    /// the vertical speed while the glass leaves the surface. The strongest weight cue: with
    /// every transport of a placement alike, 0.4 alone let the baseline reach 77 %. 0.35, about
    /// the trial-to-trial spread (`onset_order_spread`) and the placement habits.
    pub heavy_onset_order: f64,
    /// Lift height change for heavy glasses, mm (negative: lifted less). −6, below the lift
    /// height's spreads (`lift_spread_mm`, `subject_lift_spread_mm`).
    pub heavy_lift_mm: f64,
    /// Subjects differ in how much weight shows: each scales the weight effects by a factor
    /// drawn uniformly from `1 ± this` (some barely react to weight at all).
    pub weight_sensitivity_spread: f64,
    /// Trial-to-trial spread (standard deviation) of the speed profile's onset order, which
    /// masks the weight's effect on lift-off in single trials. 0.25 (0.15 before the
    /// calibration): no one lifts a glass twice the same way.
    pub onset_order_spread: f64,
    /// Extra onset order when the glass leaves a shelf slot (shelf → scale): it is drawn
    /// straight out from under the shelf above before the hand speeds up, so the lift-off is
    /// slow whatever the weight. With `slot_entry_offset_order` this makes the direction
    /// change the speed profile more than weight does, as the paper suspects of the real data.
    /// 0.6: more than the weight's onset effect (the calibration's choice; the paper gives no
    /// number).
    pub slot_exit_onset_order: f64,
    /// Extra offset order when the glass is set into a shelf slot (scale → shelf): a longer,
    /// gentler deceleration into the narrow slot (the speed peak comes earlier). 0.6, as
    /// `slot_exit_onset_order`.
    pub slot_entry_offset_order: f64,
    /// Ratio of a high-shelf to a low-shelf transport duration (the glass is lifted 300 mm
    /// more, or lowered as much); split evenly between the levels so the medians stay put.
    /// 1.08: four times the weight's duration effect, within the trial spread.
    pub high_shelf_duration_ratio: f64,
    /// Ratio of a scale → shelf to a shelf → scale transport duration (setting a glass into a
    /// slot asks for more precision than onto the scale); split evenly between the directions.
    /// 1.08, as `high_shelf_duration_ratio`.
    pub into_slot_duration_ratio: f64,
    /// Subjects have their own habits per placement (direction × shelf level × slot, 16 in
    /// all): each draws, once per placement, an onset order offset from a normal with this
    /// standard deviation. Consistent within a subject, unknown for a held-out one, so it
    /// masks the weight's effect on lift-off across subjects (leave-one-subject-out). 0.3, about
    /// the weight's onset effect.
    pub placement_onset_spread: f64,
    /// The same for the duration: a log-normal factor per subject and placement with this
    /// spread, centred so that it does not move the subject's median much. 0.03: small, so
    /// that the calibrated durations (subject 8's median) hold.
    pub placement_duration_spread: f64,
    /// Trial-to-trial spread (standard deviation) of the lift height, mm. Without it every
    /// transport of a placement took exactly the same path, so the curvature at the lift told
    /// the weight's few millimetres (`heavy_lift_mm`) to a deep model in every trial. 8 mm.
    pub lift_spread_mm: f64,
    /// Trial-to-trial spread (standard deviation, per axis) of the path's via-points (the lift
    /// points and the points in front of a slot), mm: real paths wander by a few centimetres.
    /// 15 mm.
    pub path_spread_mm: f64,
    /// Spread (standard deviation) across subjects of their habitual lift height, mm. 8 mm.
    pub subject_lift_spread_mm: f64,
    /// Median reach duration (rest → glass), seconds.
    pub reach_s: f64,
    /// Median return duration (glass → rest), seconds.
    pub return_s: f64,
    /// Reaction time from the key press to the start of the reach, seconds.
    pub reaction_s: f64,
    /// Time the hand stays on the glass before lifting it, seconds.
    pub grasp_s: f64,
    /// Time the hand stays on the glass after setting it down, seconds.
    pub release_s: f64,
    /// Time at rest before the next key press, seconds.
    pub rest_s: f64,
    /// Log-normal spread of the non-transport phase durations.
    pub phase_spread: f64,
    /// Mean amplitude of physiological tremor (per axis), mm.
    pub tremor_mm: f64,
    /// Lowest tremor frequency, Hz.
    pub tremor_min_hz: f64,
    /// Highest tremor frequency, Hz.
    pub tremor_max_hz: f64,
    /// White measurement noise of each marker coordinate, mm.
    pub marker_noise_mm: f64,
    /// Amplitude of the slow hand-orientation wobble, radians.
    pub orientation_wobble_rad: f64,
    /// Probability that a marker is hidden while deep in a lower right shelf slot.
    pub shelf_occlusion: f64,
    /// The same for the upper right slots (partly hidden by the shelf's side wall).
    pub upper_shelf_occlusion: f64,
    /// Rate of brief random dropouts per marker, per second.
    pub dropout_rate_hz: f64,
    /// Mean duration of a brief dropout, seconds.
    pub dropout_s: f64,
    /// Exposure time of each camera frame, seconds: the image integrates the scene over the
    /// exposure that ends at the frame's acquisition, so fast movements blur. 0 renders an instant.
    pub camera_exposure_s: f64,
    /// Sensor noise of the camera: standard deviation per pixel and channel, in grey levels of
    /// 255, drawn anew for every frame. Dense flow reads some of it as motion.
    pub camera_noise_sd: f64,
    /// Marker layout of the mocap Bottles.
    pub layout: MarkerLayout,
    /// Session clock time of the first subject's first sample (Unix seconds).
    pub start_time: f64,
    /// Optotrak stream timing.
    pub mocap: StreamTiming,
    /// Camera stream timing.
    pub camera: StreamTiming,
    /// Key-press stream timing (rate unused: one message per press).
    pub keys: StreamTiming,
}

impl Default for SynthParams {
    fn default() -> Self {
        SynthParams {
            not_careful_median_s: 1.47,
            subject_spread_s: 0.15,
            careful_ratio: 1.40,
            careful_ratio_spread: 0.06,
            trial_spread: 0.08,
            distance_exponent: 0.3,
            always_careful_subject: 8,
            always_careful_median_s: 2.04,
            not_careful_peak_at: 0.47,
            careful_peak_at: 0.40,
            profile_order: 2.0,
            careful_extra_order: 0.6,
            lift_mm: 60.0,
            careful_lift_mm: 40.0,
            heavy_duration_ratio: 1.02,
            heavy_onset_order: 0.35,
            heavy_lift_mm: -6.0,
            weight_sensitivity_spread: 0.8,
            onset_order_spread: 0.25,
            slot_exit_onset_order: 0.6,
            slot_entry_offset_order: 0.6,
            high_shelf_duration_ratio: 1.08,
            into_slot_duration_ratio: 1.08,
            placement_onset_spread: 0.3,
            placement_duration_spread: 0.03,
            lift_spread_mm: 8.0,
            path_spread_mm: 15.0,
            subject_lift_spread_mm: 8.0,
            reach_s: 0.95,
            return_s: 1.0,
            reaction_s: 0.45,
            grasp_s: 0.4,
            release_s: 0.35,
            rest_s: 0.8,
            phase_spread: 0.12,
            tremor_mm: 0.25,
            tremor_min_hz: 8.0,
            tremor_max_hz: 12.0,
            marker_noise_mm: 0.05,
            orientation_wobble_rad: 0.05,
            shelf_occlusion: 0.85,
            upper_shelf_occlusion: 0.25,
            dropout_rate_hz: 0.3,
            dropout_s: 0.06,
            camera_exposure_s: 0.02,
            camera_noise_sd: 1.0,
            layout: MarkerLayout::XyzVisible,
            start_time: 1_600_000_000.0,
            mocap: StreamTiming {
                rate_hz: 100.0,
                jitter_s: 0.0002,
                clock_offset_s: 0.0,
                latency_s: 0.002,
                drop_probability: 0.0,
            },
            // The camera grabs at 30 Hz and about 22 frames a second arrive: 27 % are lost on
            // the way, each on its own, so the flow between two stored frames spans one, two or
            // more grabs. Part of the camera's calibration (reports/calibration.md): the clean
            // 22 Hz camera let the flow CNN-LSTM read weight at 72.5 %, the paper's 54.5.
            camera: StreamTiming {
                rate_hz: 30.0,
                jitter_s: 0.005,
                clock_offset_s: 0.0,
                latency_s: 0.008,
                drop_probability: 0.27,
            },
            keys: StreamTiming {
                rate_hz: 0.0,
                jitter_s: 0.001,
                clock_offset_s: 0.0,
                latency_s: 0.001,
                drop_probability: 0.0,
            },
        }
    }
}

impl SynthParams {
    /// The parameters as the table a synthetic `session.toml` stores under `[source.params]`.
    pub fn to_table(&self) -> toml::Table {
        toml::Table::try_from(self).expect("SynthParams always serialise to a TOML table")
    }

    /// Reads the parameters back from a session's `[source.params]` table and checks them.
    pub fn from_table(table: &toml::Table) -> Result<SynthParams, String> {
        // Through the text form, so that an error shows the offending key and value.
        let text = toml::to_string(table).map_err(|e| format!("source.params: {e}"))?;
        let params: SynthParams = toml::from_str(&text)
            .map_err(|e: toml::de::Error| format!("source.params: {}", e.to_string().trim_end()))?;
        params
            .validate()
            .map_err(|e| format!("source.params: {e}"))?;
        Ok(params)
    }

    /// Checks that the parameters describe a possible experiment.
    pub fn validate(&self) -> Result<(), String> {
        self.validate_signs()?;
        for (name, v) in [
            ("not_careful_peak_at", self.not_careful_peak_at),
            ("careful_peak_at", self.careful_peak_at),
        ] {
            if !(0.2..=0.8).contains(&v) {
                return Err(format!("{name} = {v} must be within 0.2..=0.8"));
            }
        }
        for (name, v) in [
            ("shelf_occlusion", self.shelf_occlusion),
            ("upper_shelf_occlusion", self.upper_shelf_occlusion),
            ("mocap.drop_probability", self.mocap.drop_probability),
            ("camera.drop_probability", self.camera.drop_probability),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} = {v} must be a probability"));
            }
        }
        let frame_s = 1.0 / self.camera.rate_hz;
        if self.camera_exposure_s >= frame_s {
            return Err(format!(
                "camera_exposure_s = {} must be shorter than a frame (1 / camera.rate_hz = {frame_s:.4} s)",
                self.camera_exposure_s
            ));
        }
        if !(self.tremor_min_hz > 0.0 && self.tremor_max_hz >= self.tremor_min_hz) {
            return Err("tremor band must satisfy 0 < tremor_min_hz ≤ tremor_max_hz".into());
        }
        if !(0.0..=1.0).contains(&self.weight_sensitivity_spread) {
            return Err(format!(
                "weight_sensitivity_spread = {} must be within 0..=1",
                self.weight_sensitivity_spread
            ));
        }
        if self.lift_mm + 2.0 * self.heavy_lift_mm < 0.0
            || self.careful_lift_mm + 2.0 * self.heavy_lift_mm < 0.0
        {
            return Err("heavy_lift_mm makes a lift height negative".into());
        }
        Ok(())
    }

    /// The sizes and durations that must be positive, and the spreads and the rest that must
    /// not be negative.
    fn validate_signs(&self) -> Result<(), String> {
        let positive = [
            ("not_careful_median_s", self.not_careful_median_s),
            ("careful_ratio", self.careful_ratio),
            ("always_careful_median_s", self.always_careful_median_s),
            ("profile_order", self.profile_order),
            ("heavy_duration_ratio", self.heavy_duration_ratio),
            ("high_shelf_duration_ratio", self.high_shelf_duration_ratio),
            ("into_slot_duration_ratio", self.into_slot_duration_ratio),
            ("reach_s", self.reach_s),
            ("return_s", self.return_s),
            ("dropout_s", self.dropout_s),
            ("mocap.rate_hz", self.mocap.rate_hz),
            ("camera.rate_hz", self.camera.rate_hz),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} = {v} must be a positive number"));
            }
        }
        let non_negative = [
            ("subject_spread_s", self.subject_spread_s),
            ("careful_ratio_spread", self.careful_ratio_spread),
            ("trial_spread", self.trial_spread),
            ("careful_extra_order", self.careful_extra_order),
            ("heavy_onset_order", self.heavy_onset_order),
            ("onset_order_spread", self.onset_order_spread),
            ("slot_exit_onset_order", self.slot_exit_onset_order),
            ("slot_entry_offset_order", self.slot_entry_offset_order),
            ("placement_onset_spread", self.placement_onset_spread),
            ("placement_duration_spread", self.placement_duration_spread),
            ("lift_spread_mm", self.lift_spread_mm),
            ("path_spread_mm", self.path_spread_mm),
            ("subject_lift_spread_mm", self.subject_lift_spread_mm),
            ("reaction_s", self.reaction_s),
            ("grasp_s", self.grasp_s),
            ("release_s", self.release_s),
            ("rest_s", self.rest_s),
            ("phase_spread", self.phase_spread),
            ("tremor_mm", self.tremor_mm),
            ("marker_noise_mm", self.marker_noise_mm),
            ("dropout_rate_hz", self.dropout_rate_hz),
            ("lift_mm", self.lift_mm),
            ("careful_lift_mm", self.careful_lift_mm),
            ("camera_exposure_s", self.camera_exposure_s),
            ("camera_noise_sd", self.camera_noise_sd),
        ];
        for (name, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} = {v} must be ≥ 0"));
            }
        }
        Ok(())
    }
}
