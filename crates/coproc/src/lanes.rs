//! One co-processor shared by several host threads ("lanes"), so that the host walks one
//! band of rays while the co-processor intersects another's batches (the thesis's ping-pong,
//! 3.2.2, across bands as well as across tasks).
//!
//! [`with_lanes`] runs a dispatcher thread that owns the co-processor. Each [`Lane`] is a
//! [`Coprocessor`] itself: what a lane starts goes to the dispatcher, which starts tasks in the
//! order they arrive as the co-processor's slots free up, and hands each finished task back to
//! the lane that started it, under the lane's own id. A lane sees its own tasks return in the
//! order it started them, as from any backend.
//!
//! ```
//! use coray_coproc::{cpu::CpuCoprocessor, lanes::with_lanes, protocol::*, Coprocessor};
//! let mut co = CpuCoprocessor::new(None);
//! let ts = with_lanes(&mut co, 2, |lanes| {
//!     std::thread::scope(|s| {
//!         let hs: Vec<_> = lanes.into_iter().enumerate().map(|(k, mut lane)| s.spawn(move || {
//!             let mut task = TaskBuilder::new(Program::ClosestHit, lane.bundles());
//!             let ray = WireRay { origin: [0.2, 0.2, 1.0 + k as f32], dir: [0.0, 0.0, -1.0], tmin: 0.0, tmax: 9.0 };
//!             task.push(vec![ray], vec![[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]]);
//!             lane.start(7, task.encode()).unwrap();
//!             let done = lane.wait().unwrap();
//!             (done.id, done.results[0].t)
//!         })).collect();
//!         hs.into_iter().map(|h| h.join().unwrap()).collect::<Vec<_>>()
//!     })
//! });
//! assert_eq!(ts, vec![(7, 1.0), (7, 2.0)]);
//! ```

use crate::protocol::{Bundles, Held};
use crate::{Completed, CoprocError, Coprocessor};
use std::collections::VecDeque;
use std::sync::mpsc::{channel, Receiver, Sender, TryRecvError};

/// A task a lane started: `(lane, the lane's id for it, the buffer)`.
type Start = (usize, u64, Vec<u32>);
type Answer = Result<Completed, CoprocError>;

/// What a lane reports about the shared co-processor (fixed while it is shared).
#[derive(Clone, Debug)]
struct Info {
    name: String,
    bundles: Bundles,
    slots: usize,
    max_task_bytes: usize,
    max_batch_rays: usize,
    held: Option<Held>,
    runs_on_host: bool,
}

/// One host thread's handle on a shared co-processor (see the module documentation).
pub struct Lane {
    lane: usize,
    info: Info,
    to: Sender<Start>,
    from: Receiver<Answer>,
    in_flight: usize,
}

impl Lane {
    fn stopped(&self) -> CoprocError {
        CoprocError::Failed {
            backend: self.info.name.clone(),
            task: 0,
            message: "the co-processor's dispatcher thread stopped".into(),
        }
    }
}

impl Coprocessor for Lane {
    fn name(&self) -> String {
        self.info.name.clone()
    }
    fn bundles(&self) -> Bundles {
        self.info.bundles
    }
    fn slots(&self) -> usize {
        self.info.slots
    }
    fn max_task_bytes(&self) -> usize {
        self.info.max_task_bytes
    }
    fn max_batch_rays(&self) -> usize {
        self.info.max_batch_rays
    }
    /// A lane cannot change what the shared co-processor holds (hold before sharing it).
    fn hold(&mut self, _: Held) -> bool {
        false
    }
    fn held(&self) -> Option<&Held> {
        self.info.held.as_ref()
    }
    fn runs_on_host(&self) -> bool {
        self.info.runs_on_host
    }
    fn start(&mut self, id: u64, task: Vec<u32>) -> Result<(), CoprocError> {
        if self.in_flight >= self.info.slots {
            return Err(CoprocError::Busy { backend: self.info.name.clone(), slots: self.info.slots });
        }
        self.to.send((self.lane, id, task)).map_err(|_| self.stopped())?;
        self.in_flight += 1;
        Ok(())
    }
    fn poll(&mut self) -> Result<Option<Completed>, CoprocError> {
        if self.in_flight == 0 {
            return Ok(None);
        }
        match self.from.try_recv() {
            Ok(a) => {
                self.in_flight -= 1;
                a.map(Some)
            }
            Err(TryRecvError::Empty) => Ok(None),
            Err(TryRecvError::Disconnected) => Err(self.stopped()),
        }
    }
    fn wait(&mut self) -> Result<Completed, CoprocError> {
        if self.in_flight == 0 {
            return Err(CoprocError::Idle { backend: self.info.name.clone() });
        }
        let a = self.from.recv().map_err(|_| self.stopped())?;
        self.in_flight -= 1;
        a
    }
    fn in_flight(&self) -> usize {
        self.in_flight
    }
}

/// Shares `co` among `lanes` host threads for the duration of `f`, which gets one [`Lane`] per
/// thread (and must let them go: the dispatcher ends once every lane is dropped and every task
/// it started has come back). After a task fails, every task started later fails too, naming
/// the first failure; the co-processor's state is not trusted after that.
pub fn with_lanes<R>(co: &mut dyn Coprocessor, lanes: usize, f: impl FnOnce(Vec<Lane>) -> R) -> R {
    let info = Info {
        name: co.name(),
        bundles: co.bundles(),
        slots: co.slots(),
        max_task_bytes: co.max_task_bytes(),
        max_batch_rays: co.max_batch_rays(),
        held: co.held().cloned(),
        runs_on_host: co.runs_on_host(),
    };
    let (to, starts) = channel::<Start>();
    let mut answers = Vec::new();
    let handles: Vec<Lane> = (0..lanes.max(1))
        .map(|lane| {
            let (tx, from) = channel();
            answers.push(tx);
            Lane { lane, info: info.clone(), to: to.clone(), from, in_flight: 0 }
        })
        .collect();
    drop(to);
    std::thread::scope(|s| {
        std::thread::Builder::new()
            .name("coray-lanes".into())
            .spawn_scoped(s, move || dispatch(co, starts, answers))
            .expect("spawning the co-processor's dispatcher thread");
        f(handles)
    })
}

/// The dispatcher: starts tasks in arrival order while the co-processor has a free slot, waits
/// for the oldest otherwise, and routes each answer to its lane.
fn dispatch(co: &mut dyn Coprocessor, starts: Receiver<Start>, answers: Vec<Sender<Answer>>) {
    let mut queue: VecDeque<Start> = VecDeque::new();
    // Started and not yet back, oldest first: (lane, its id, the id given to `co`).
    let mut owners: VecDeque<(usize, u64, u64)> = VecDeque::new();
    let mut next = 0u64;
    let mut open = true;
    let mut failed: Option<String> = None;
    let name = co.name();
    let refuse = |lane: usize, id: u64, first: &str| {
        let _ = answers[lane].send(Err(CoprocError::Failed {
            backend: name.clone(),
            task: id,
            message: format!("not run: an earlier task failed ({first})"),
        }));
    };
    loop {
        while open {
            match starts.try_recv() {
                Ok(s) => queue.push_back(s),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => open = false,
            }
        }
        while co.in_flight() < co.slots() {
            let Some((lane, id, task)) = queue.pop_front() else { break };
            if let Some(first) = &failed {
                refuse(lane, id, first);
                continue;
            }
            match co.start(next, task) {
                Ok(()) => {
                    owners.push_back((lane, id, next));
                    next += 1;
                }
                Err(e) => {
                    failed = Some(e.to_string());
                    let _ = answers[lane].send(Err(e));
                }
            }
        }
        if let Some((lane, id, given)) = owners.pop_front() {
            let answer = match co.wait() {
                Ok(mut done) if done.id == given => {
                    done.id = id;
                    Ok(done)
                }
                Ok(done) => Err(CoprocError::Failed {
                    backend: name.clone(),
                    task: id,
                    message: format!("the co-processor returned task {} where {given} was due", done.id),
                }),
                Err(e) => Err(e),
            };
            if let Err(e) = &answer {
                failed.get_or_insert_with(|| e.to_string());
            }
            // A lane that gave up (an error of its own) no longer listens; that is fine.
            let _ = answers[lane].send(answer);
            continue;
        }
        if let Some(first) = failed.clone() {
            // Nothing is running: refuse what waits (the co-processor is not trusted now).
            while let Some((lane, id, _)) = queue.pop_front() {
                refuse(lane, id, &first);
            }
        }
        if !queue.is_empty() {
            continue;
        }
        if !open {
            return;
        }
        match starts.recv() {
            Ok(s) => queue.push_back(s),
            Err(_) => open = false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cpu::CpuCoprocessor;
    use crate::protocol::{Program, TaskBuilder, WireRay};

    fn task(co: &dyn Coprocessor, z: f32) -> Vec<u32> {
        let mut t = TaskBuilder::new(Program::ClosestHit, co.bundles());
        let ray = WireRay { origin: [0.2, 0.2, z], dir: [0.0, 0.0, -1.0], tmin: 0.0, tmax: 1e9 };
        t.push(vec![ray], vec![[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]]);
        t.encode()
    }

    #[test]
    fn lanes_get_their_own_tasks_back_in_order() {
        let mut co = CpuCoprocessor::new(None);
        let got = with_lanes(&mut co, 3, |lanes| {
            std::thread::scope(|s| {
                let hs: Vec<_> = lanes
                    .into_iter()
                    .enumerate()
                    .map(|(k, mut lane)| {
                        s.spawn(move || {
                            let mut seen = Vec::new();
                            let mut started = 0u64;
                            while seen.len() < 40 {
                                if started < 40 && lane.in_flight() < lane.slots() {
                                    let z = 1.0 + (k * 100) as f32 + started as f32;
                                    lane.start(started, task(&lane, z)).unwrap();
                                    started += 1;
                                    continue;
                                }
                                let d = lane.wait().unwrap();
                                seen.push((d.id, d.results[0].t));
                            }
                            assert!(lane.poll().unwrap().is_none(), "nothing left in flight");
                            seen
                        })
                    })
                    .collect();
                hs.into_iter().map(|h| h.join().unwrap()).collect::<Vec<_>>()
            })
        });
        for (k, seen) in got.iter().enumerate() {
            let want: Vec<_> = (0..40u64).map(|i| (i, 1.0 + (k * 100) as f32 + i as f32)).collect();
            assert_eq!(seen, &want, "lane {k}");
        }
    }

    #[test]
    fn a_failed_task_fails_the_later_ones() {
        let mut co = CpuCoprocessor::new(None);
        with_lanes(&mut co, 2, |mut lanes| {
            let mut b = lanes.pop().unwrap();
            let mut a = lanes.pop().unwrap();
            a.start(1, vec![0, 1, 2]).unwrap();
            let e = a.wait().unwrap_err().to_string();
            assert!(e.contains("refused"), "{e}");
            let t = task(&b, 2.0);
            b.start(5, t).unwrap();
            let e = b.wait().unwrap_err().to_string();
            assert!(e.contains("not run: an earlier task failed"), "{e}");
            assert!(a.wait().is_err(), "nothing in flight");
        });
    }
}
