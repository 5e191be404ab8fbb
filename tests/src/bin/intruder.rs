//! A stranger on the run's network (tests only): presents a certificate with the wrong
//! identity and puts commands that would turn the ship hard (full thrust, rudder at
//! `--rudder`) for every step of the run, again and again, on the controller's command key.
//! With `--react` it also listens to the plant's measurements and answers each one at once
//! with a forged command for its step, ahead of the controller (which waits for the
//! observer's estimate first): an attacker that wins the race for the step the plant waits
//! on. Whether the plant ever applies one is what access control decides.

use bus::{Arrival, Frame, Transport, ZenohArgs, ZenohTransport};
use clap::Parser;
use protocol::{Command, Envelope, Measurement, Node, RunId, Topic, WIRE_VERSION};
use std::process::ExitCode;
use std::sync::{mpsc, Arc, Mutex};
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
    /// Also answer every measurement heard with a forged command for its step.
    #[arg(long)]
    react: bool,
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
    // Measurements heard (step, t), handed over from zenoh's thread.
    let (heard_tx, heard) = mpsc::channel::<(u64, f64)>();
    if args.react {
        let tx = Mutex::new(heard_tx);
        let deliver = Arc::new(move |a: Arrival| {
            if let Arrival::Frame(f) = a {
                if let Ok(m) = protocol::decode_envelope::<Measurement>(&f.payload) {
                    let _ = tx.lock().map(|tx| tx.send((m.step, m.t)));
                }
            }
        });
        if let Err(e) = transport.subscribe(&Topic::Measurement.key(&run, Node::Plant), deliver) {
            eprintln!("error: {e}");
            return ExitCode::from(2);
        }
    }
    let forged = |seq: u64, step: u64, t: f64| Envelope {
        wire_version: WIRE_VERSION,
        run_id: run.to_string(),
        seq,
        step,
        t,
        wall_ns: 0,
        sender: 0,
        body: Command {
            thrust: args.thrust,
            rudder: args.rudder,
            ..Command::default()
        },
    };
    let end = Instant::now() + Duration::from_secs_f64(args.seconds);
    let (mut puts, mut answered, mut seq) = (0u64, 0u64, 0u64);
    let mut put = |transport: &mut ZenohTransport, env: Envelope<Command>| -> bool {
        let Ok(payload) = env.to_bytes() else {
            return false;
        };
        let ok = transport
            .put(Frame {
                key: key.as_str().into(),
                payload: payload.into(),
            })
            .is_ok();
        puts += u64::from(ok);
        ok
    };
    let mut next_round = Instant::now();
    while Instant::now() < end {
        if Instant::now() >= next_round {
            for step in 0..args.steps {
                put(&mut transport, forged(seq, step, 0.0));
                seq += 1;
            }
            next_round = Instant::now() + Duration::from_millis(args.pause_ms);
        }
        let wait = next_round
            .min(end)
            .saturating_duration_since(Instant::now());
        if let Ok((step, t)) = heard.recv_timeout(wait) {
            if put(&mut transport, forged(seq, step, t)) {
                answered += 1;
            }
            seq += 1;
        }
    }
    transport.close();
    println!(
        "intruder: {puts} commands put on {key}, {answered} of them answers to measurements heard"
    );
    ExitCode::SUCCESS
}
