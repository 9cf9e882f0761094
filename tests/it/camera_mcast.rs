//! A Bayer camera as icub-main connects one: a real YARP 3.5 writer (the Python bindings'
//! `BufferedPortImageMono`, sending a mono mosaic) connected to the service's camera port with
//! `mcast+recv.bayer+method.nearest`. The service joins the group, demosaics every frame
//! (`careful::flow::bayer`) and counts them as camera images in `status`, none undecodable.
//!
//! Runs in a private network namespace whose loopback carries multicast
//! (`crates/yarp/tests/it/common/netns.rs`); skipped, saying why, without real YARP or root.

use crate::common::netns;
use crate::common::real_yarp;

use careful::experiment::ports::{ServicePort, DEFAULT_PREFIX};
use careful::infer::Models;
use careful::service::engine::ModelEngine;
use careful::service::serve::{ServeConfig, Service};
use careful::service::wire;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};
use yarp::nameclient::NameClient;
use yarp::nameserver::NameServer;
use yarp::rpc::RpcClient;
use yarp_proto::bottle::Bottle;

fn models_dir() -> PathBuf {
    std::env::var_os("CAREFUL_MODELS_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("models"))
}

#[test]
fn a_bayer_camera_over_mcast_is_demosaiced_and_counted() {
    let test = "a_bayer_camera_over_mcast_is_demosaiced_and_counted";
    if !netns::in_private_net(module_path!(), test) {
        return;
    }
    let Some(bin) = real_yarp::require_yarp(test) else {
        return;
    };
    let rt = real_yarp::runtime();
    let server = rt.block_on(NameServer::bind("127.0.0.1:0")).unwrap();
    let port = server.local_addr().port();
    let names = NameClient::new("127.0.0.1", port);
    let config = ServeConfig::default();
    let models = Models::load_for(&models_dir(), config.camera.flow.method).unwrap();
    let service = rt
        .block_on(Service::start(
            config,
            names.clone(),
            Box::new(ModelEngine::new(models)),
            wire::encoder(),
            Some(careful::service::rpc::hook()),
        ))
        .expect("the service starts");
    let mut w = real_yarp::YarpWorld::new(bin, port);
    let camera = ServicePort::Camera.name(DEFAULT_PREFIX);
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/crates/yarp/tests/peers/yarp_image_peer.py"
    );
    let mut rpc = rt
        .block_on(RpcClient::connect(
            &names,
            &ServicePort::Rpc.name(DEFAULT_PREFIX),
            "/test/rpc",
            Duration::from_secs(10),
        ))
        .unwrap();
    // The camera's status line once `n` images in all arrived (taken, or dropped keep-newest
    // while the flow was behind: the writer does not pace itself).
    let mut camera_line = |n: u64, w: &mut real_yarp::YarpWorld, writer: usize| {
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let reply = rt
                .block_on(rpc.call(&Bottle::parse_text("status")))
                .unwrap();
            let text = reply.to_text();
            let line = text
                .split('"')
                .find(|l| l.starts_with("camera "))
                .unwrap_or("")
                .to_string();
            let count = |after: &str, before: &str| -> u64 {
                line.split(before)
                    .next()
                    .and_then(|l| l.rsplit(after).next())
                    .and_then(|v| v.trim().parse().ok())
                    .unwrap_or(0)
            };
            let received = count(": ", " messages");
            let dropped = count("dropped ", ", duplicated");
            if received + dropped >= n {
                return line;
            }
            assert!(
                Instant::now() < deadline,
                "the camera never counted {n} images: {line}\npeer: {:?}",
                w.child(writer).try_wait()
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    };
    let mosaic = |w: &mut real_yarp::YarpWorld, name: &str, width: &str, n: &str| {
        w.spawn(
            "python",
            &[
                script,
                "write",
                "--name",
                name,
                "--to",
                &camera,
                "--carrier",
                "mcast+recv.bayer+method.nearest",
                "--mono",
                "--width",
                width,
                "--height",
                "240",
                "--n",
                n,
            ],
        )
    };
    let writer = mosaic(&mut w, "/cam/bayer", "320", "6");
    let line = camera_line(6, &mut w, writer);
    // Demosaiced to rgb and taken as the camera: no frame refused.
    assert!(line.contains("320x240 images"), "{line}");
    assert!(line.contains("undecodable 0"), "{line}");
    // A mosaic of odd width is none: the frames are refused, counted, the port carries on.
    // (The port keeps the newest image while the camera thread is behind, so some of the
    // three may be dropped before they are looked at.)
    let odd = mosaic(&mut w, "/cam/odd", "321", "3");
    let line = camera_line(9, &mut w, odd);
    let undecodable = ["undecodable 1,", "undecodable 2,", "undecodable 3,"];
    assert!(undecodable.iter().any(|u| line.contains(u)), "{line}");
    service.stop();
    rt.block_on(service.wait());
    rt.block_on(server.shutdown());
}
