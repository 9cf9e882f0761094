pub mod attack;
pub mod real_yarp;
pub mod svg;
pub mod wire;
