//! Sensor sources: the serial protocol and its depth frames, unprojection
//! to point clouds, and the sources that deliver frames (serial; replay and
//! DepthAI land with issue #5's remaining work).

pub mod protocol;
