use bus::{Bus, Incoming, ZenohArgs};
use protocol::{Node, RunId, Topic, Command};
use std::time::{Duration, Instant};
fn main() {
    let run = RunId::new("pp").unwrap();
    let port = Bus::free_loopback_port().unwrap();
    let a = ZenohArgs { listen: vec![format!("tcp/127.0.0.1:{port}")], ..Default::default() };
    let b = ZenohArgs { connect: vec![format!("tcp/127.0.0.1:{port}")], ..Default::default() };
    let mut ping = Bus::open(&a, run.clone(), Node::Plant).unwrap();
    let mut pong = Bus::open(&b, run.clone(), Node::Controller).unwrap();
    ping.subscribe(Topic::Command).unwrap();
    pong.subscribe(Topic::Measurement).unwrap();
    ping.advertise(Topic::Measurement).unwrap();
    pong.advertise(Topic::Command).unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let h = std::thread::spawn(move || {
        loop {
            match pong.recv_timeout(Duration::from_secs(2)) {
                Some(Incoming::Data { payload, .. }) => {
                    let env = pong.decode::<protocol::Measurement>(Topic::Measurement, &payload).unwrap();
                    pong.publish(Topic::Command, env.step, 0.0, &Command::default()).unwrap();
                }
                _ => break,
            }
        }
    });
    let n = 20000;
    let t = Instant::now();
    for k in 0..n {
        ping.publish(Topic::Measurement, k, 0.0, &protocol::Measurement::default()).unwrap();
        loop {
            if let Some(Incoming::Data { .. }) = ping.recv_timeout(Duration::from_secs(2)) { break; }
        }
    }
    let dt = t.elapsed().as_secs_f64();
    println!("{} rt/s, {:.1} us per rt", n as f64 / dt, dt / n as f64 * 1e6);
    h.join().unwrap();
}
