use std::time::{Duration, Instant};
use zenoh::{Wait, qos::CongestionControl};
fn cfg(listen: Option<u16>, connect: Option<u16>) -> zenoh::Config {
    let mut c = zenoh::Config::default();
    c.insert_json5("mode", "\"peer\"").unwrap();
    c.insert_json5("scouting/multicast/enabled", "false").unwrap();
    if std::env::var("LOWLAT").is_ok() { c.insert_json5("transport/unicast/lowlatency", "true").unwrap(); c.insert_json5("transport/unicast/qos/enabled", "false").unwrap(); }
    if let Ok(v) = std::env::var("BACKOFF") { c.insert_json5("transport/link/tx/queue/backoff", &v).unwrap(); }
    if let Some(p) = listen { c.insert_json5("listen/endpoints", &format!("[\"tcp/127.0.0.1:{p}\"]")).unwrap(); }
    else { c.insert_json5("listen/endpoints", "[]").unwrap(); }
    if let Some(p) = connect { c.insert_json5("connect/endpoints", &format!("[\"tcp/127.0.0.1:{p}\"]")).unwrap(); }
    c
}
fn main() {
    let role = std::env::args().nth(1).unwrap();
    let port: u16 = std::env::args().nth(2).unwrap().parse().unwrap();
    if role == "pong" {
        let b = zenoh::open(cfg(None, Some(port))).wait().unwrap();
        let pub_b = b.declare_publisher("t/pong").congestion_control(CongestionControl::Block).express(true).wait().unwrap();
        if std::env::var("CB").is_ok() {
            let _sub = b.declare_subscriber("t/ping").callback(move |s| { pub_b.put(s.payload().clone()).wait().unwrap(); }).wait().unwrap();
            std::thread::sleep(Duration::from_secs(8));
            return;
        }
        let sub_b = b.declare_subscriber("t/ping").wait().unwrap();
        while let Ok(Some(s)) = sub_b.recv_timeout(Duration::from_secs(3)) { pub_b.put(s.payload().clone()).wait().unwrap(); }
        return;
    }
    let a = zenoh::open(cfg(Some(port), None)).wait().unwrap();
    let sub_a = a.declare_subscriber("t/pong").wait().unwrap();
    let pub_a = a.declare_publisher("t/ping").congestion_control(CongestionControl::Block).express(true).wait().unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let n = 20000;
    let mut lat = Vec::with_capacity(n);
    let t = Instant::now();
    for _ in 0..n {
        let t0 = Instant::now();
        pub_a.put(vec![0u8; 64]).wait().unwrap();
        sub_a.recv().unwrap();
        lat.push(t0.elapsed().as_secs_f64() * 1e6);
    }
    let dt = t.elapsed().as_secs_f64();
    lat.sort_by(|a, b| a.partial_cmp(b).unwrap());
    println!("2 procs: {:.0} rt/s, p50 {:.1} us", n as f64 / dt, lat[n / 2]);
}
