//! Node loops taking turns on one thread: the in-memory run without thread hand-overs.
//!
//! Over the memory transport a lockstep step is a chain of hand-overs (plant → observer →
//! controller → plant, and each sink), and between threads each costs a wake-up of a blocked
//! thread: tens of µs, against the step's few µs of computation. Here each node loop is a
//! stackful coroutine (`corosensei`) of the thread that runs the [`Scheduler`]: where a loop
//! would block on its inbox ([`Bus::recv_timeout`](crate::Bus::recv_timeout), through
//! [`idle`]) or sleep ([`pause`]), it suspends instead, and the thread's own code (the root:
//! the launcher's trace sink) gives every loop a turn whenever it would block itself. A
//! hand-over is then a switch of stacks, and the loops' code is the same as on threads or in
//! processes: nothing in a node knows whether it runs here.
//!
//! Rules the loops keep: no lock guard is held across a wait on the inbox or a pause (on
//! threads that would deadlock as well); a transport callback does not wait; and no loop (nor
//! the root) runs longer than a step's timeout without a wait, or the loops that check their
//! deadline before they look at their inbox would fail for want of a turn.
//!
//! Everything here is per thread: a thread without a scheduler ([`active`] false) blocks as
//! before, so processes and the thread-based tests are unchanged.

use corosensei::stack::DefaultStack;
use corosensei::{Coroutine, CoroutineResult, Yielder};
use std::cell::{Cell, RefCell};
use std::time::{Duration, Instant};

/// Stack of each loop: mapped at once, committed as it is used.
const STACK_BYTES: usize = 16 << 20;

/// The longest the root sleeps when no loop moved: what a thread outside the scheduler
/// (the fault layer's timer, delivering frames it delayed) may have put in an inbox meanwhile
/// is seen at most this late.
const IDLE_NAP: Duration = Duration::from_millis(1);

type Turn = Yielder<(), Instant>;
type Task = Coroutine<(), Instant, Ended, DefaultStack>;

/// How a loop ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ended {
    /// Returned `Ok`.
    Done,
    /// Returned an error (its text).
    Failed(String),
    /// Panicked (the panic's message).
    Panicked(String),
}

thread_local! {
    /// The loops of this thread's scheduler (`None`: none installed).
    static TASKS: RefCell<Option<Vec<Slot>>> = const { RefCell::new(None) };
    /// The running loop's yielder (null: the root is running).
    static CURRENT: Cell<*const Turn> = const { Cell::new(std::ptr::null()) };
    /// Bumped whenever a loop or the root took something from its inbox or its wait ended:
    /// a round of turns that did not bump it changed nothing.
    static MOVED: Cell<u64> = const { Cell::new(0) };
    /// A round of turns is going on (a loop that waits then suspends; the root does not
    /// start another round from inside one).
    static IN_ROUND: Cell<bool> = const { Cell::new(false) };
    /// The scheduler is dropping its loops: the unwinding that corosensei starts in each is
    /// not a panic of the loop, and goes on.
    static DROPPING: Cell<bool> = const { Cell::new(false) };
}

struct Slot {
    name: String,
    task: Option<Task>,
    ended: Option<Ended>,
}

/// Whether the waits of this thread take turns (a scheduler is installed on it, or this
/// is one of its loops).
pub fn active() -> bool {
    TASKS.with(|t| t.borrow().is_some()) || !CURRENT.with(Cell::get).is_null()
}

/// Something moved (an inbox gave an item, a wait ended): the next round is not idle.
pub fn moved() {
    MOVED.with(|m| m.set(m.get().wrapping_add(1)));
}

/// Wait for a moment, at most until `until`: a loop suspends and gets its next turn; the
/// root gives every loop a turn (and, when none moved, sleeps a little). The caller looks at
/// its inbox again afterwards, and at the clock: once `until` has passed, it calls
/// [`moved`] (its wait ended) and stops waiting. (No clock is read here: a lockstep step
/// passes through a few of these waits, and the reads were a tenth of its time.) On a thread
/// without a scheduler: sleeps until `until`.
pub fn idle(until: Instant) {
    let current = CURRENT.with(Cell::get);
    if !current.is_null() {
        // The bus's one `unsafe` (tests/tests/layout.rs): corosensei hands a loop its yielder as a
        // reference, and a wait deep inside the loop's code has no way to it but this pointer.
        // SAFETY: `current` was set by the running loop's own body from that reference, which
        // lives as long as the loop's stack; this code runs on that stack (CURRENT is reset to
        // null whenever a turn ends, so only the running loop sees it set).
        #[allow(unsafe_code)]
        let turn = unsafe { &*current };
        turn.suspend(until);
        // Back on this loop's stack: it is the running one again.
        CURRENT.with(|c| c.set(current));
    } else if IN_ROUND.with(Cell::get) || !active() {
        std::thread::sleep(until.saturating_duration_since(Instant::now()));
    } else {
        let before = MOVED.with(Cell::get);
        let next = round();
        if MOVED.with(Cell::get) == before {
            let now = Instant::now();
            let nap = next.map_or(until, |n| until.min(n)).min(now + IDLE_NAP);
            std::thread::sleep(nap.saturating_duration_since(now));
        }
    }
}

/// Sleep for `d`, taking turns where a scheduler runs (a loop's pause lets the others go on).
pub fn pause(d: Duration) {
    if !active() {
        std::thread::sleep(d);
        return;
    }
    let until = Instant::now() + d;
    while Instant::now() < until {
        idle(until);
    }
    moved();
}

/// Ends a round however it ends (a panic out of a turn included): the root is running again.
struct RoundEnd;

impl Drop for RoundEnd {
    fn drop(&mut self) {
        CURRENT.with(|c| c.set(std::ptr::null()));
        IN_ROUND.with(|r| r.set(false));
    }
}

/// One turn for every loop that has not ended; the earliest time one of them waits for
/// (none if none waits).
fn round() -> Option<Instant> {
    let mut next: Option<Instant> = None;
    IN_ROUND.with(|r| r.set(true));
    let _end = RoundEnd;
    let count = TASKS.with(|t| t.borrow().as_ref().map_or(0, Vec::len));
    for i in 0..count {
        // Take the loop out while it runs: nothing of the scheduler is borrowed across a turn.
        let taken = TASKS.with(|t| {
            t.borrow_mut()
                .as_mut()
                .and_then(|slots| slots.get_mut(i))
                .and_then(|s| s.task.take())
        });
        let Some(mut task) = taken else { continue };
        let result = task.resume(());
        CURRENT.with(|c| c.set(std::ptr::null()));
        TASKS.with(|t| {
            if let Some(slot) = t.borrow_mut().as_mut().and_then(|s| s.get_mut(i)) {
                match result {
                    CoroutineResult::Yield(until) => {
                        next = Some(next.map_or(until, |n| n.min(until)));
                        slot.task = Some(task);
                    }
                    CoroutineResult::Return(ended) => {
                        moved();
                        slot.ended = Some(ended);
                    }
                }
            }
        });
    }
    next
}

/// The loops of one thread. Made on the thread that runs them; dropping it drops the loops
/// that have not ended (their stacks unwind).
pub struct Scheduler {
    _not_send: std::marker::PhantomData<*const ()>,
}

impl Scheduler {
    /// Install a scheduler on this thread. Fails if one is installed already.
    pub fn install() -> Result<Scheduler, String> {
        TASKS.with(|t| {
            let mut t = t.borrow_mut();
            if t.is_some() {
                return Err("a scheduler is already installed on this thread".to_string());
            }
            *t = Some(Vec::new());
            Ok(Scheduler {
                _not_send: std::marker::PhantomData,
            })
        })
    }

    /// Add a loop (`name` for its status); it runs at the next round. Its number.
    pub fn spawn(
        &self,
        name: &str,
        body: impl FnOnce() -> Result<(), String> + 'static,
    ) -> Result<usize, String> {
        let stack = DefaultStack::new(STACK_BYTES)
            .map_err(|e| format!("cannot map a stack for the {name} loop: {e}"))?;
        // Boxed: corosensei moves the closure onto the new stack, and a loop's state (a bus,
        // a plant) is too big for that.
        let body: Box<dyn FnOnce() -> Result<(), String>> = Box::new(body);
        let task: Task = Coroutine::with_stack(stack, move |turn: &Turn, ()| {
            CURRENT.with(|c| c.set(turn as *const Turn));
            match std::panic::catch_unwind(std::panic::AssertUnwindSafe(body)) {
                Ok(Ok(())) => Ended::Done,
                Ok(Err(e)) => Ended::Failed(e),
                Err(payload) if DROPPING.with(Cell::get) => std::panic::resume_unwind(payload),
                Err(payload) => Ended::Panicked(
                    payload
                        .downcast_ref::<&str>()
                        .map(|s| s.to_string())
                        .or_else(|| payload.downcast_ref::<String>().cloned())
                        .unwrap_or_else(|| "(no message)".into()),
                ),
            }
        });
        TASKS.with(|t| {
            let mut t = t.borrow_mut();
            let slots = t.as_mut().ok_or("no scheduler on this thread")?;
            slots.push(Slot {
                name: name.to_string(),
                task: Some(task),
                ended: None,
            });
            Ok(slots.len() - 1)
        })
    }

    /// How loop `i` ended (`None`: still running).
    pub fn ended(&self, i: usize) -> Option<Ended> {
        TASKS.with(|t| {
            t.borrow()
                .as_ref()
                .and_then(|s| s.get(i))
                .and_then(|s| s.ended.clone())
        })
    }

    /// The name loop `i` was spawned with.
    pub fn name(&self, i: usize) -> Option<String> {
        TASKS.with(|t| {
            t.borrow()
                .as_ref()
                .and_then(|s| s.get(i))
                .map(|s| s.name.clone())
        })
    }

    /// Whether every loop has ended.
    pub fn all_ended(&self) -> bool {
        TASKS.with(|t| {
            t.borrow()
                .as_ref()
                .is_none_or(|s| s.iter().all(|s| s.ended.is_some()))
        })
    }

    /// Give the loops turns until every one has ended (they end by their own timeouts, as
    /// threads do when they are joined).
    pub fn run_to_end(&self) {
        while !self.all_ended() {
            idle(Instant::now() + IDLE_NAP);
        }
    }
}

impl Drop for Scheduler {
    fn drop(&mut self) {
        // Unfinished loops are dropped here: corosensei unwinds their stacks, and a loop that
        // waits then (a `Drop` that waits) must not start another round.
        CURRENT.with(|c| c.set(std::ptr::null()));
        IN_ROUND.with(|r| r.set(true));
        DROPPING.with(|d| d.set(true));
        let slots = TASKS.with(|t| t.borrow_mut().take());
        drop(slots);
        DROPPING.with(|d| d.set(false));
        IN_ROUND.with(|r| r.set(false));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::rc::Rc;
    use std::sync::mpsc;

    /// A channel whose receiver waits the cooperative way (as the bus's inbox does).
    fn recv(rx: &mpsc::Receiver<u64>, timeout: Duration) -> Option<u64> {
        let until = Instant::now() + timeout;
        loop {
            match rx.try_recv() {
                Ok(v) => {
                    moved();
                    return Some(v);
                }
                Err(mpsc::TryRecvError::Disconnected) => return None,
                Err(mpsc::TryRecvError::Empty) => {}
            }
            if Instant::now() >= until {
                moved();
                return None;
            }
            idle(until);
        }
    }

    #[test]
    fn two_loops_and_the_root_play_ping_pong_on_one_thread() {
        let sched = Scheduler::install().unwrap();
        assert!(active());
        assert!(Scheduler::install().is_err(), "one scheduler a thread");
        let (to_a, a_in) = mpsc::channel::<u64>();
        let (to_b, b_in) = mpsc::channel::<u64>();
        let (to_root, root_in) = mpsc::channel::<u64>();
        let threads = Rc::new(Cell::new(0usize));
        let here = std::thread::current().id();
        let (seen_a, seen_b) = (threads.clone(), threads.clone());
        const N: u64 = 10_000;
        let seed = to_a.clone();
        // a: passes each k on to b; b: each k to the root and k + 1 back to a; a ends at N.
        let a = sched
            .spawn("a", move || {
                while let Some(k) = recv(&a_in, Duration::from_secs(2)) {
                    seen_a.set(seen_a.get() + usize::from(std::thread::current().id() == here));
                    if k == N {
                        return Ok(());
                    }
                    to_b.send(k).map_err(|e| e.to_string())?;
                }
                Err("a timed out".into())
            })
            .unwrap();
        let b = sched
            .spawn("b", move || {
                while let Some(k) = recv(&b_in, Duration::from_secs(2)) {
                    seen_b.set(seen_b.get() + usize::from(std::thread::current().id() == here));
                    to_root.send(k).map_err(|e| e.to_string())?;
                    to_a.send(k + 1).map_err(|e| e.to_string())?;
                }
                Ok(())
            })
            .unwrap();
        seed.send(0).unwrap();
        // The root takes every k from b, in order, while it drives the loops.
        let mut got = Vec::new();
        while let Some(k) = recv(&root_in, Duration::from_secs(2)) {
            got.push(k);
            if k + 1 == N {
                break;
            }
        }
        assert_eq!(got, (0..N).collect::<Vec<_>>());
        sched.run_to_end();
        assert_eq!(sched.ended(a), Some(Ended::Done));
        assert_eq!(
            sched.ended(b),
            Some(Ended::Done),
            "b ends when a's end closes its inbox"
        );
        // a took 0..=N, b 0..N: every one of them on the root's thread.
        assert_eq!(threads.get(), 2 * N as usize + 1);
    }

    #[test]
    fn a_loop_that_fails_or_panics_says_so_and_a_pause_lets_the_others_run() {
        let sched = Scheduler::install().unwrap();
        let ticks = Rc::new(Cell::new(0u32));
        let t = ticks.clone();
        let sleeper = sched
            .spawn("sleeper", move || {
                let start = Instant::now();
                pause(Duration::from_millis(30));
                let slept = start.elapsed();
                if t.get() == 0 {
                    return Err("nobody ran while it paused".into());
                }
                if slept < Duration::from_millis(30) {
                    return Err(format!("woke after {slept:?}"));
                }
                Ok(())
            })
            .unwrap();
        let t = ticks.clone();
        let ticker = sched
            .spawn("ticker", move || {
                for _ in 0..5 {
                    t.set(t.get() + 1);
                    pause(Duration::from_millis(2));
                }
                Ok(())
            })
            .unwrap();
        let failing = sched.spawn("failing", || Err("no plant".into())).unwrap();
        let panicking = sched
            .spawn("panicking", || -> Result<(), String> {
                panic!("at step 3")
            })
            .unwrap();
        sched.run_to_end();
        assert_eq!(sched.ended(sleeper), Some(Ended::Done));
        assert_eq!(sched.ended(ticker), Some(Ended::Done));
        assert_eq!(ticks.get(), 5);
        assert_eq!(sched.ended(failing), Some(Ended::Failed("no plant".into())));
        assert_eq!(
            sched.ended(panicking),
            Some(Ended::Panicked("at step 3".into()))
        );
        assert_eq!(sched.name(ticker).as_deref(), Some("ticker"));
        drop(sched);
        assert!(
            !active(),
            "the thread blocks as before once the scheduler is gone"
        );
    }

    #[test]
    fn a_dropped_scheduler_unwinds_the_loops_that_still_wait() {
        let sched = Scheduler::install().unwrap();
        let dropped = Rc::new(Cell::new(false));
        struct Flag(Rc<Cell<bool>>);
        impl Drop for Flag {
            fn drop(&mut self) {
                self.0.set(true);
            }
        }
        let flag = Flag(dropped.clone());
        sched
            .spawn("forever", move || {
                let _flag = flag;
                loop {
                    pause(Duration::from_secs(3600));
                }
            })
            .unwrap();
        // One round starts it; it waits.
        idle(Instant::now());
        assert!(!sched.all_ended());
        drop(sched);
        assert!(dropped.get(), "its stack was unwound");
    }
}
