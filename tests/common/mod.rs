pub mod real_yarp;
