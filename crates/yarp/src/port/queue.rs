//! The bounded queues between a port and its connections: a reader's [`SendQueue`] (full: the
//! oldest message goes) and an input port's [`Inbox`] (its [`InputPolicy`]).

use crate::message::{Delivery, Outgoing};
use crate::port::InputPolicy;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use tokio::sync::Notify;

/// A reader's bounded send queue: a full queue drops its oldest message.
#[derive(Debug)]
pub(crate) struct SendQueue {
    pub(crate) items: Mutex<VecDeque<Arc<Outgoing>>>,
    pub(crate) notify: Notify,
    pub(crate) cap: usize,
    pub(crate) dropped: AtomicU64,
    pub(crate) closing: AtomicBool,
    /// A message taken from the queue whose sending (and ack) is not finished.
    pub(crate) in_flight: AtomicBool,
}

impl SendQueue {
    pub(crate) fn new(cap: usize) -> SendQueue {
        SendQueue {
            items: Mutex::new(VecDeque::with_capacity(cap.min(64))),
            notify: Notify::new(),
            cap: cap.max(1),
            dropped: AtomicU64::new(0),
            closing: AtomicBool::new(false),
            in_flight: AtomicBool::new(false),
        }
    }

    /// Queues `m`; returns true when this push dropped the first message ever for this reader.
    pub(crate) fn push(&self, m: Arc<Outgoing>) -> bool {
        let mut first_drop = false;
        {
            let mut q = self.items.lock().expect("queue lock");
            if q.len() >= self.cap {
                q.pop_front();
                first_drop = self.dropped.fetch_add(1, Ordering::Relaxed) == 0;
            }
            q.push_back(m);
        }
        self.notify.notify_one();
        first_drop
    }

    /// Takes the next message, marking it in flight until [`Self::sent`].
    pub(crate) fn pop(&self) -> Option<Arc<Outgoing>> {
        let mut q = self.items.lock().expect("queue lock");
        let m = q.pop_front();
        if m.is_some() {
            self.in_flight.store(true, Ordering::SeqCst);
        }
        m
    }

    /// The message taken by the last `pop` is sent (and acked, on tcp) or failed.
    pub(crate) fn sent(&self) {
        self.in_flight.store(false, Ordering::SeqCst);
    }

    pub(crate) fn len(&self) -> usize {
        self.items.lock().expect("queue lock").len()
    }

    /// Messages not yet delivered: queued plus the one in flight.
    pub(crate) fn pending(&self) -> usize {
        self.len() + usize::from(self.in_flight.load(Ordering::SeqCst))
    }

    pub(crate) fn close(&self) {
        self.closing.store(true, Ordering::SeqCst);
        self.notify.notify_one();
    }
}

/// The input port's buffer of unread deliveries.
#[derive(Debug)]
pub(crate) struct Inbox {
    pub(crate) items: Mutex<VecDeque<Delivery>>,
    pub(crate) readable: Notify,
    pub(crate) space: Notify,
    pub(crate) policy: InputPolicy,
    pub(crate) dropped: AtomicU64,
    pub(crate) closed: AtomicBool,
}

impl Inbox {
    pub(crate) fn new(policy: InputPolicy) -> Inbox {
        Inbox {
            items: Mutex::new(VecDeque::new()),
            readable: Notify::new(),
            space: Notify::new(),
            policy,
            dropped: AtomicU64::new(0),
            closed: AtomicBool::new(false),
        }
    }

    pub(crate) async fn push(&self, d: Delivery) {
        match self.policy {
            InputPolicy::KeepNewest => {
                let mut q = self.items.lock().expect("inbox lock");
                if !q.is_empty() {
                    self.dropped.fetch_add(q.len() as u64, Ordering::Relaxed);
                    q.clear();
                }
                q.push_back(d);
            }
            InputPolicy::Fifo { bound } => loop {
                let waiter = self.space.notified();
                {
                    let mut q = self.items.lock().expect("inbox lock");
                    if q.len() < bound.max(1) || self.closed.load(Ordering::SeqCst) {
                        q.push_back(d);
                        break;
                    }
                }
                waiter.await;
            },
        }
        self.readable.notify_one();
    }

    pub(crate) fn try_pop(&self) -> Option<Delivery> {
        let d = self.items.lock().expect("inbox lock").pop_front();
        if d.is_some() {
            self.space.notify_one();
        }
        d
    }

    pub(crate) async fn pop(&self) -> Option<Delivery> {
        loop {
            let waiter = self.readable.notified();
            if let Some(d) = self.try_pop() {
                return Some(d);
            }
            if self.closed.load(Ordering::SeqCst) {
                return None;
            }
            waiter.await;
        }
    }

    pub(crate) fn close(&self) {
        self.closed.store(true, Ordering::SeqCst);
        self.readable.notify_waiters();
        self.readable.notify_one();
        self.space.notify_waiters();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::message::Payload;
    use yarp_proto::bottle::Bottle;
    use yarp_proto::command::PortCommand;

    #[test]
    fn slow_reader_queue_drops_oldest() {
        let q = SendQueue::new(2);
        let m = |k: i32| {
            Arc::new(Outgoing {
                command: PortCommand::data(),
                payload: Payload::from(Bottle::new().with(k)),
            })
        };
        assert!(!q.push(m(1)));
        assert!(!q.push(m(2)));
        assert!(q.push(m(3)));
        assert!(!q.push(m(4)));
        assert_eq!(q.dropped.load(Ordering::Relaxed), 2);
        let first = q.pop().unwrap();
        assert_eq!(
            Bottle::decode(&first.payload.blocks()[0]).unwrap(),
            Bottle::new().with(3)
        );
    }
}
