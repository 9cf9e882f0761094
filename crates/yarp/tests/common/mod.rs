pub mod cpp_peer;
pub mod real_yarp;
pub mod wire;
