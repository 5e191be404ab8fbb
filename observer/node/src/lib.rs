//! The observer node as a function over a [`Bus`]: on measurement k it publishes the estimate
//! for step k+1 (and estimate 0, its initial state, on measurement 0), as the step protocol of
//! the `protocol` crate says. It ends when the plant ends the run.

use bus::{Bus, BusError, Incoming, PlantWatch};
use observer::{Observer, Update};
use protocol::{Data, EndOfRun, Estimate, EventKind, Measurement, ObserverConfig, Topic};
use std::convert::Infallible;
use std::time::{Duration, Instant};

/// How long the observer waits for one message before it checks its timeouts again.
pub const POLL: Duration = Duration::from_millis(100);

/// How the observer runs: as every node that follows the plant.
pub type Options = bus::Follow;

/// Why the observer's run failed.
#[derive(Debug, thiserror::Error)]
pub enum ObserverError {
    #[error(transparent)]
    Bus(#[from] BusError),
    #[error("debug crash at step {0} (--debug-crash-at-step)")]
    DebugCrash(u64),
    #[error("the observer model: {0}")]
    Model(Box<dyn std::error::Error + Send + Sync>),
    #[error("no measurement for {secs:.1} s (waiting for step {step} on {key}): is the plant running with run id `{run}`?")]
    NoMeasurement {
        secs: f64,
        step: u64,
        key: String,
        run: String,
    },
}

/// Subscribe to measurements, the end of run and liveliness; declare the estimate publisher.
pub fn subscribe(bus: &mut Bus) -> Result<(), BusError> {
    bus.subscribe(Topic::Measurement)?;
    bus.subscribe(Topic::End)?;
    bus.watch_liveliness()?;
    bus.advertise(Topic::Estimate)
}

/// The observer's state between messages.
/// What starts an observer at its first measurement: our configuration (the library's
/// [`Observer::start`]), or a foreign model (an FMU in the `fmu-node` process).
pub trait ObserverStart {
    type Model: ObserverModel;
    /// The observer at step `k` from its first measurement; estimate k is its estimate.
    fn start(
        &mut self,
        k: u64,
        first: &Measurement,
    ) -> Result<Self::Model, <Self::Model as ObserverModel>::Error>;
}

/// What estimates the current: our library ([`Observer`]) or a foreign model. The loop calls
/// it in the order of the step protocol; the library's implementation delegates, so the loop
/// over it is the loop as before.
pub trait ObserverModel {
    type Error: std::error::Error + Send + Sync + 'static;
    /// The estimate now.
    fn estimate(&self) -> Estimate;
    /// One step with measurement m (what it could use of it).
    fn update(&mut self, m: &Measurement) -> Result<Update, Self::Error>;
    /// One step without a measurement.
    fn predict(&mut self) -> Result<(), Self::Error>;
}

impl ObserverStart for ObserverConfig {
    type Model = Observer;
    #[inline]
    fn start(&mut self, _k: u64, first: &Measurement) -> Result<Observer, Infallible> {
        Ok(Observer::start(self, first))
    }
}

impl ObserverModel for Observer {
    type Error = Infallible;
    #[inline]
    fn estimate(&self) -> Estimate {
        Observer::estimate(self)
    }
    #[inline]
    fn update(&mut self, m: &Measurement) -> Result<Update, Infallible> {
        Ok(Observer::update(self, m))
    }
    #[inline]
    fn predict(&mut self) -> Result<(), Infallible> {
        Observer::predict(self);
        Ok(())
    }
}

impl ObserverError {
    fn model(e: impl std::error::Error + Send + Sync + 'static) -> ObserverError {
        ObserverError::Model(Box::new(e))
    }
}

struct Follower<S: ObserverStart> {
    start: S,
    observer: Option<S::Model>,
    /// The next measurement expected.
    expected: u64,
    /// Since which step the observer predicts without measurements.
    degraded_since: Option<u64>,
}

impl<S: ObserverStart> Follower<S> {
    /// Measurement k will not come (the fault layer lost it): prediction only over
    /// [t_k, t_k+1], estimate k+1 out. A lost measurement of a past step changes nothing.
    fn lost(&mut self, bus: &mut Bus, opts: &Options, k: u64) -> Result<bool, ObserverError> {
        if k != self.expected || k >= opts.steps {
            return Ok(false);
        }
        let Some(observer) = &mut self.observer else {
            return Ok(false);
        };
        observer.predict().map_err(ObserverError::model)?;
        let estimate = observer.estimate();
        self.degrade(
            bus,
            k,
            opts.h,
            format!("measurement {k} lost: prediction only"),
        )?;
        bus.publish(k + 1, (k + 1) as f64 * opts.h, &estimate)?;
        self.expected = k + 1;
        Ok(true)
    }

    fn degrade(&mut self, bus: &mut Bus, k: u64, h: f64, why: String) -> Result<(), BusError> {
        if self.degraded_since.is_none() {
            self.degraded_since = Some(k);
            bus.event(EventKind::Degraded, k, k as f64 * h, why)?;
        }
        Ok(())
    }

    fn recover(&mut self, bus: &mut Bus, k: u64, h: f64) -> Result<(), BusError> {
        if let Some(since) = self.degraded_since.take() {
            bus.event(
                EventKind::Recovered,
                k,
                k as f64 * h,
                format!(
                    "measurements again at step {k}, after {} steps of prediction",
                    k - since
                ),
            )?;
        }
        Ok(())
    }

    /// Measurement k: estimate k+1 out (and estimate 0 first on k = 0). Returns whether it
    /// was taken (not stale, not past the run's last step).
    fn measurement(
        &mut self,
        bus: &mut Bus,
        opts: &Options,
        k: u64,
        t: f64,
        m: &Measurement,
    ) -> Result<bool, ObserverError> {
        if k > opts.steps {
            bus.event(
                EventKind::StaleMessage,
                self.expected,
                t,
                format!("measurement {k} is past the run's last step {}", opts.steps),
            )?;
            return Ok(false);
        }
        if k < self.expected && self.observer.is_none() {
            // A restarted observer: the steps before its rejoin are not its own.
            return Ok(false);
        }
        if k < self.expected {
            bus.event(
                EventKind::StaleMessage,
                k,
                t,
                format!("measurement {k} after {}", self.expected),
            )?;
            return Ok(false);
        }
        let observer = match &mut self.observer {
            Some(o) => o,
            None => {
                // Estimate k is its initial state (x̂ = x_k, ŷ = y_k, V̂ = 0): at step 0, or
                // at the step a restarted observer rejoins at.
                let started = self.start.start(k, m).map_err(ObserverError::model)?;
                let o = self.observer.insert(started);
                bus.publish(k, t, &o.estimate())?;
                o
            }
        };
        if k < opts.steps {
            // The full step, the step without a position fix (a slower GNSS: the rest of the
            // measurement is used, not a fault), or a prediction.
            let used = observer.update(m).map_err(ObserverError::model)?;
            let estimate = observer.estimate();
            if used != Update::Predicted {
                self.recover(bus, k, opts.h)?;
            } else {
                self.degrade(
                    bus,
                    k,
                    opts.h,
                    format!(
                        "measurement {k} has a quantity that is not available: prediction only"
                    ),
                )?;
            }
            let t_next = (k + 1) as f64 * opts.h;
            bus.publish(k + 1, t_next, &estimate)?;
        }
        self.expected = k.saturating_add(1);
        Ok(true)
    }
}

/// Run the observer until the plant's end of run; returns it.
pub fn run<S: ObserverStart>(
    mut bus: Bus,
    start: S,
    opts: &Options,
) -> Result<EndOfRun, ObserverError> {
    bus.declare_alive()?;
    let mut f = Follower {
        start,
        observer: None,
        expected: opts.start_step,
        degraded_since: None,
    };
    let mut deadline = Instant::now() + opts.start_timeout;
    let mut plant = PlantWatch::new(opts.reconnect);
    let end = loop {
        plant.check(f.expected)?;
        if Instant::now() > deadline {
            let run = bus.run_id().clone();
            return Err(ObserverError::NoMeasurement {
                secs: opts.step_timeout.as_secs_f64(),
                step: f.expected,
                key: Topic::Measurement.pattern(&run),
                run: run.to_string(),
            });
        }
        match bus.recv_timeout(POLL)? {
            Some(Incoming::Node { node, alive }) => plant.note(node, alive),
            Some(Incoming::Data {
                data: Data::Measurement(env),
                ..
            }) => {
                if opts.crash_at == Some(env.step) {
                    return Err(ObserverError::DebugCrash(env.step));
                }
                // Only a measurement taken restarts the step timeout (not a replayed one).
                let taken = f.measurement(&mut bus, opts, env.step, env.t, &env.body)?;
                if taken {
                    deadline = Instant::now() + opts.step_timeout;
                }
            }
            Some(Incoming::Lost {
                topic: Topic::Measurement,
                step,
                ..
            }) => {
                let predicted = f.lost(&mut bus, opts, step)?;
                if predicted {
                    deadline = Instant::now() + opts.step_timeout;
                }
            }
            Some(Incoming::Data {
                data: Data::End(env),
                ..
            }) => break env.body,
            _ => {}
        }
    };
    let last = f.expected.min(opts.steps);
    let left = bus.finish(last, last as f64 * opts.h, opts.linger)?;
    bus::warn_sinks_left(protocol::Node::Observer, &left);
    Ok(end)
}

#[cfg(test)]
mod tests {
    use super::*;
    use bus::MemoryNetwork;
    use protocol::{EndReason, Node, RunId};

    #[test]
    fn estimates_run_one_step_ahead_and_the_run_ends_with_the_plant() {
        let net = MemoryNetwork::new();
        let run = RunId::new("obs").unwrap();
        let config = ObserverConfig {
            k_x1: 4.0,
            k_y1: 4.0,
            k_x2: 0.05,
            k_y2: 0.05,
            h: 0.05,
            v_max: 4.0,
        };
        let mut ctrl = Bus::new(Box::new(net.transport()), run.clone(), Node::Controller);
        ctrl.subscribe(Topic::Estimate).unwrap();
        ctrl.subscribe(Topic::Done).unwrap();
        let mut bus = Bus::new(Box::new(net.transport()), run.clone(), Node::Observer);
        subscribe(&mut bus).unwrap();
        let opts = Options {
            steps: 2,
            h: 0.05,
            start_timeout: Duration::from_secs(5),
            step_timeout: Duration::from_secs(5),
            linger: Duration::from_secs(1),
            start_step: 0,
            rejoin: false,
            lockstep: true,
            crash_at: None,
            tolerate_observer_loss: false,
            reconnect: Duration::ZERO,
        };
        let observer = std::thread::spawn(move || run_observer(bus, config, opts));
        let mut plant = Bus::new(Box::new(net.transport()), run.clone(), Node::Plant);
        let ms: Vec<Measurement> = (0..3)
            .map(|k| Measurement {
                x: k as f64,
                y: 200.0,
                u_r: 5.0,
                ..Measurement::default()
            })
            .collect();
        for (k, m) in ms.iter().enumerate() {
            plant.publish(k as u64, k as f64 * 0.05, m).unwrap();
        }
        let end = EndOfRun {
            steps: 3,
            deadline_misses: 0,
            recorder_wait_ms: 0,
            reason: EndReason::Completed,
        };
        plant.publish(3, 0.1, &end).unwrap();
        assert_eq!(observer.join().unwrap().unwrap(), end);
        // The same estimates from the library, independently.
        let mut reference = Observer::start(&config, &ms[0]);
        let mut expected = vec![(0, reference.estimate())];
        for (k, m) in ms.iter().take(2).enumerate() {
            reference.update(m);
            expected.push((k as u64 + 1, reference.estimate()));
        }
        let mut got = Vec::new();
        let mut tally = None;
        for item in ctrl.drain().unwrap() {
            match item {
                Incoming::Data {
                    data: Data::Estimate(e),
                    ..
                } => got.push((e.step, e.body)),
                Incoming::Data {
                    data: Data::Done(d),
                    from,
                } => tally = Some((from, d.body)),
                _ => {}
            }
        }
        assert_eq!(got, expected);
        let (from, done) = tally.unwrap();
        assert_eq!(from, Node::Observer);
        assert_eq!(done.published[0].key, "observer/estimate");
        assert_eq!(done.published[0].messages, 3);
    }

    fn run_observer(
        bus: Bus,
        config: ObserverConfig,
        opts: Options,
    ) -> Result<EndOfRun, ObserverError> {
        run(bus, config, &opts)
    }
}
