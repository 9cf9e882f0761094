pub mod real_yarp;
pub mod wire;
