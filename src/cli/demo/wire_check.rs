//! Part 1 of `careful demo`: a writer and a reader port on the name server, connected with the
//! admin dialogue `yarp connect` uses; Bottles and 320×240 images across, with what crossed and
//! how fast.

use super::{now, percentiles_us, DemoArgs};
use anyhow::{bail, Context};
use std::time::{Duration, Instant};
use yarp::input::InputPort;
use yarp::nameclient::NameClient;
use yarp::output::OutputPort;
use yarp::port::{InputPolicy, PortOptions};
use yarp_proto::bottle::{Bottle, Value};
use yarp_proto::carrier::Carrier;
use yarp_proto::image::{Image, PixelCode};
use yarp_proto::stamp::Stamp;

/// Opens and connects the demo's two ports, sends the Bottles and images, closes the ports.
pub(super) async fn check(
    args: &DemoArgs,
    names: &NameClient,
    carrier: Carrier,
) -> anyhow::Result<()> {
    let queue = args.bottles.max(args.images).max(16);
    let opts = PortOptions {
        reader_queue: queue,
        input_policy: InputPolicy::Fifo { bound: queue },
        ..PortOptions::default()
    };
    let out = OutputPort::open("/careful/demo/out:o", names, opts.clone()).await?;
    let inp = InputPort::open("/careful/demo/in:i", names, opts).await?;
    yarp::remote::connect(names, out.name(), inp.name(), Some(carrier))
        .await
        .context("connecting the demo ports")?;
    let deadline = Instant::now() + Duration::from_secs(5);
    while out.outputs().is_empty() {
        if Instant::now() > deadline {
            bail!("the writer never connected to the reader");
        }
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    println!(
        "ports: {} ({}) -> {} ({}) over {carrier}",
        out.name(),
        out.addr(),
        inp.name(),
        inp.addr()
    );
    bottles_at_full_speed(&out, &inp, args.bottles).await?;
    bottles_paced(&out, &inp, args.bottles.min(500)).await?;
    images(&out, &inp, args.images).await?;
    let dropped: u64 = out.outputs().iter().map(|o| o.dropped).sum::<u64>() + inp.dropped();
    println!("dropped: {dropped}");
    out.close().await?;
    inp.close().await?;
    Ok(())
}

/// One MoCap-like frame: 15 markers × (x y z visible).
fn frame(k: usize) -> Bottle {
    (0..60)
        .map(|i| {
            let v = if i % 4 == 3 {
                0.0
            } else {
                100.0 * (i / 4) as f64 + 0.25 * k as f64
            };
            Value::Float64(v)
        })
        .collect()
}

/// `n` Bottles as fast as they go, with the one-way delay of each.
async fn bottles_at_full_speed(out: &OutputPort, inp: &InputPort, n: usize) -> anyhow::Result<()> {
    let start = Instant::now();
    let mut delays = Vec::with_capacity(n);
    let mut first: Option<(Stamp, Bottle)> = None;
    let sender = async {
        for k in 0..n {
            out.write(frame(k), Some(Stamp::new(k as i32, now())));
            if k % 64 == 63 {
                tokio::task::yield_now().await;
            }
        }
    };
    let receiver = async {
        for _ in 0..n {
            let Some(d) = inp.read_timeout(Duration::from_secs(10)).await else {
                bail!("a Bottle did not arrive within 10 s");
            };
            let arrived = now();
            let stamp = d.stamp.context("a Bottle arrived without its envelope")?;
            delays.push(arrived - stamp.time);
            if first.is_none() {
                first = Some((stamp, d.bottle()?));
            }
        }
        Ok(())
    };
    let ((), received) = tokio::join!(sender, receiver);
    received?;
    let secs = start.elapsed().as_secs_f64();
    if let Some((stamp, b)) = &first {
        let text = b.to_text();
        let shown: String = text.chars().take(72).collect();
        println!(
            "first Bottle: envelope {stamp}, {} values: {shown} …",
            b.len()
        );
    }
    let (p50, p99) = percentiles_us(delays);
    println!(
        "Bottles, as fast as they go: {} crossed in {:.3} s = {:.0} msg/s \
         (one-way delay with the queue full: p50 {:.0} µs, p99 {:.0} µs)",
        n,
        secs,
        n as f64 / secs,
        p50,
        p99
    );
    Ok(())
}

/// `paced` Bottles paced like the Optotrak (here 1 kHz, ten times its rate): what one sample
/// waits.
async fn bottles_paced(out: &OutputPort, inp: &InputPort, paced: usize) -> anyhow::Result<()> {
    let mut delays = Vec::with_capacity(paced);
    let mut tick = tokio::time::interval(Duration::from_millis(1));
    for k in 0..paced {
        tick.tick().await;
        out.write(frame(k), Some(Stamp::new(k as i32, now())));
        let d = inp
            .read_timeout(Duration::from_secs(10))
            .await
            .context("a paced Bottle did not arrive within 10 s")?;
        delays.push(now() - d.stamp.map(|s| s.time).unwrap_or(0.0));
    }
    let (p50, p99) = percentiles_us(delays);
    println!("Bottles, paced at 1 kHz: {paced} crossed; one-way latency p50 {p50:.0} µs, p99 {p99:.0} µs");
    Ok(())
}

/// `n` 320×240 rgb images, a moving gradient so each frame differs, checked on arrival.
async fn images(out: &OutputPort, inp: &InputPort, n: usize) -> anyhow::Result<()> {
    let mut img = Image::new(PixelCode::RGB, 320, 240)?;
    let start = Instant::now();
    let mut delays = Vec::with_capacity(n);
    let mut checked = 0usize;
    let sender = async {
        for k in 0..n {
            for y in 0..240usize {
                for (x, px) in img.row_mut(y).chunks_exact_mut(3).enumerate() {
                    px.copy_from_slice(&[(x + k) as u8, y as u8, k as u8]);
                }
            }
            out.write(&img, Some(Stamp::new(k as i32, now())));
            tokio::task::yield_now().await;
        }
    };
    let receiver = async {
        for k in 0..n {
            let Some(d) = inp.read_timeout(Duration::from_secs(10)).await else {
                bail!("image {k} did not arrive within 10 s");
            };
            let arrived = now();
            let got = d.image()?;
            if (got.width, got.height, got.code) != (320, 240, PixelCode::RGB) {
                bail!("image {k} arrived as {got:?}");
            }
            if got.row(17)[3 * 5..3 * 5 + 3] != [(5 + k) as u8, 17, k as u8] {
                bail!("image {k} pixels changed on the way");
            }
            checked += 1;
            delays.push(arrived - d.stamp.map(|s| s.time).unwrap_or(arrived));
        }
        Ok(())
    };
    let ((), received) = tokio::join!(sender, receiver);
    received?;
    let secs = start.elapsed().as_secs_f64();
    let (p50, p99) = percentiles_us(delays);
    let bytes = (n * img.encoded_len()) as f64;
    println!(
        "images: {checked} of 320×240 rgb ({} bytes each) crossed in {secs:.3} s = {:.0} frames/s, {:.0} MB/s; \
         one-way latency p50 {p50:.0} µs, p99 {p99:.0} µs",
        img.encoded_len(),
        n as f64 / secs,
        bytes / secs / 1e6,
    );
    Ok(())
}
