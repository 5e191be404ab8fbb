//! A stranger on the run's network (tests only): presents a certificate with the wrong
//! identity and puts commands that would turn the ship hard (full thrust, rudder at
//! `--rudder`) for every step of the run, again and again, on the controller's command key.
//! Whether the plant ever applies one is what access control decides.

use bus::{Frame, Transport, ZenohArgs, ZenohTransport};
use clap::Parser;
use protocol::{Command, Envelope, Node, RunId, Topic, WIRE_VERSION};
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(Parser)]
struct Args {
    #[arg(long)]
    run_id: String,
    /// Steps to forge commands for (0..steps), each round.
    #[arg(long, default_value_t = 400)]
    steps: u64,
    /// How long to keep putting, s.
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// Pause between rounds, ms.
    #[arg(long, default_value_t = 500)]
    pause_ms: u64,
    /// The forged rudder angle, rad.
    #[arg(long, default_value_t = 0.3)]
    rudder: f64,
    /// The forged thrust, N.
    #[arg(long, default_value_t = 1.0e5)]
    thrust: f64,
    #[command(flatten)]
    zenoh: ZenohArgs,
}

fn main() -> ExitCode {
    let args = Args::parse();
    let run = match RunId::new(&args.run_id) {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let session = match args.zenoh.open("intruder") {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    };
    let mut transport = ZenohTransport::new(session, args.zenoh.connect.clone());
    let key = Topic::Command.key(&run, Node::Controller);
    let end = Instant::now() + Duration::from_secs_f64(args.seconds);
    let mut puts = 0u64;
    let mut seq = 0u64;
    while Instant::now() < end {
        for step in 0..args.steps {
            let env = Envelope {
                wire_version: WIRE_VERSION,
                run_id: run.to_string(),
                seq,
                step,
                t: 0.0,
                wall_ns: 0,
                sender: 0,
                body: Command {
                    thrust: args.thrust,
                    rudder: args.rudder,
                    ..Command::default()
                },
            };
            seq += 1;
            let Ok(payload) = env.to_bytes() else {
                continue;
            };
            if transport
                .put(Frame {
                    key: key.clone(),
                    payload,
                })
                .is_ok()
            {
                puts += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(args.pause_ms));
    }
    transport.close();
    println!("intruder: {puts} commands put on {key}");
    ExitCode::SUCCESS
}
