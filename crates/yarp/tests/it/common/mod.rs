pub mod cpp_peer;
pub mod image_peer;
pub mod netns;
pub mod real_yarp;
pub mod wire;
