pub mod attack;
#[path = "../../crates/yarp/tests/common/real_yarp.rs"]
pub mod real_yarp;
pub mod svg;
#[path = "../../crates/yarp/tests/common/wire.rs"]
pub mod wire;
