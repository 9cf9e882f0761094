//! YARP port names of the set-up and of the service, and the formats of the messages they carry.
//!
//! Sources (what a recording names its streams after, whether recorded live, imported from the
//! published dataset or synthesised): the Optotrak's marker stream, the iCub's left camera and
//! the experimenter's key-press sender. The service's own ports sit under a prefix (`--name`,
//! default [`DEFAULT_PREFIX`]) as YARP modules do: `<prefix>/mocap:i` and so on.

/// The Optotrak marker stream: one Bottle per frame (see [`super::markers`]), 100 Hz.
pub const MOCAP_PORT: &str = "/optotrak/markers:o";

/// The iCub's left eye camera: `yarp::sig::Image`, 320×240 at 22 Hz.
pub const CAMERA_PORT: &str = "/icub/cam/left";

/// The key-press sender: one Bottle per press, each press starts a trial.
pub const KEYS_PORT: &str = "/keyboard/keys:o";

/// The service's default port prefix.
pub const DEFAULT_PREFIX: &str = "/careful";

/// Nominal rate of the Optotrak stream, Hz.
pub const MOCAP_RATE_HZ: f64 = 100.0;

/// Nominal rate of the iCub camera, Hz (also the models' frame rate).
pub const CAMERA_RATE_HZ: f64 = 22.0;

/// The service's ports, by role.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ServicePort {
    /// Optotrak frames in.
    Mocap,
    /// Camera images in.
    Camera,
    /// Key presses in.
    Keys,
    /// Predictions out.
    Prediction,
    /// Remote procedure calls.
    Rpc,
    /// One flat float64 Bottle per feature frame, for yarpscope (`proto/scope.md`).
    Scope,
    /// The camera image as the flow used it, annotated, for yarpview (`proto/debug-image.md`).
    DebugImage,
}

impl ServicePort {
    /// Every port of the service.
    pub const ALL: [ServicePort; 7] = [
        ServicePort::Mocap,
        ServicePort::Camera,
        ServicePort::Keys,
        ServicePort::Prediction,
        ServicePort::Rpc,
        ServicePort::Scope,
        ServicePort::DebugImage,
    ];

    /// The name's suffix after the prefix (`/mocap:i`, …).
    pub fn suffix(self) -> &'static str {
        match self {
            ServicePort::Mocap => "/mocap:i",
            ServicePort::Camera => "/camera:i",
            ServicePort::Keys => "/keys:i",
            ServicePort::Prediction => "/prediction:o",
            ServicePort::Rpc => "/rpc",
            ServicePort::Scope => "/scope:o",
            ServicePort::DebugImage => "/debug/image:o",
        }
    }

    /// The full port name under `prefix` (e.g. `/careful` → `/careful/mocap:i`).
    pub fn name(self, prefix: &str) -> String {
        format!("{}{}", prefix.trim_end_matches('/'), self.suffix())
    }
}

/// The text of the key press that starts trial `n` as the synthetic and imported sessions write
/// it (`key <n>`). The service accepts any Bottle as a press: only its arrival and envelope count.
pub fn key_press_text(n: u32) -> String {
    format!("key {n}")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn service_names_follow_the_prefix() {
        assert_eq!(ServicePort::Mocap.name("/careful"), "/careful/mocap:i");
        assert_eq!(ServicePort::Rpc.name("/lab/careful/"), "/lab/careful/rpc");
        assert_eq!(
            ServicePort::Prediction.name(DEFAULT_PREFIX),
            "/careful/prediction:o"
        );
    }
}
