//! Inference memory planned by liveness: where each tensor of a no-gradient
//! step lives, decided offline from the graph before anything runs.
//!
//! Without gradients nothing is saved for backward, so a tensor's span is
//! free as soon as the last op that reads it has run. A [`LivePlan`] holds
//! two buffers per tape node (its output, live from the node to its last
//! reader, and its temporary workspace plus the saved values that no-grad
//! throws away, live during the node only); [`LivePlan::assign`] places
//! them with a greedy rule in the style of TensorFlow Lite Micro's memory
//! planner: buffers one after another, each at the lowest offset that
//! overlaps no already placed buffer whose lifetime intersects its own
//! (or in the smallest such gap), in three orders (decreasing size as
//! TFLM does, decreasing size times lifetime, increasing first node),
//! keeping the strategy with the lowest peak. The scratch a step needs is then close to the peak of live
//! tensors ([`LivePlan::peak`]), not their sum.
//!
//! A training step's plan ([`LivePlan::training`]) places the forward
//! values of a step that records gradients the same way, over a longer
//! time axis: the forward pass is times `0 .. n`, the reverse pass runs
//! node `j`'s backward at [`backward_time`]`(n, j)` (`n .. 2 n`). A value
//! lives from its node to its last reader in either pass
//! ([`LivePlan::read_back`]: each op declares what its backward reads, see
//! `nn::graph::Planner::training_live`), together with what its node saves
//! for backward. What only the forward pass reads (a convolution's output
//! under an instance norm, which differentiates from its own output; the
//! operands of an addition) is free for later tensors as soon as it has
//! been read. The gradients have their own plan ([`GradPlan`]) in a region
//! above the values'. A tape under a training plan reads each value at its
//! planned time in the reverse pass too, so a backward that reads what its
//! op did not declare is `Freed`, never stale data.
//!
//! The plan lives in caller memory (`&mut [PlanBuf]`, [`LivePlan::buffers_for`]
//! entries); nothing allocates. `nn::graph::Planner::live` records it from
//! the very graph the step records, and `Tape::set_plan` makes the tape put
//! each output at its planned offset instead of bumping. The tape checks
//! every node against the plan (same output length, same workspace) and
//! refuses to read a tensor past its planned last reader, so a graph that
//! differs from its plan is an error value, never silent corruption.

use super::TapeError;

/// `last` of a tensor the caller reads after the step (kept to the end).
pub const KEEP: u32 = u32::MAX;

/// One buffer of a plan: `len` f32 written by node `first`, read up to node
/// `last` (inclusive), placed at `off` in the scratch region.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct PlanBuf {
    pub len: usize,
    pub first: u32,
    pub last: u32,
    pub off: usize,
    /// Which buffer this is (`2 * node` output, `2 * node + 1` workspace);
    /// keeps the slot order while `assign` sorts.
    id: u32,
    /// Next placed buffer in offset order (during `assign`).
    next: u32,
    /// 1 + the slot of the buffer whose span this output takes (0: none;
    /// see [`LivePlan::alias`]).
    alias: u32,
    /// 1 + the first (lowest) node whose backward reads this output (0:
    /// none; see [`LivePlan::read_back`]).
    back: u32,
}

const NONE: u32 = u32::MAX;

/// A liveness plan over caller memory. Nodes are counted from the step's
/// first non-parameter node (tape node `params + i` is plan node `i`), so
/// one plan fits any tape whose parameters come first, however many there
/// are (two networks on one tape, say). Node `i` owns buffers `2 i`
/// (output) and `2 i + 1` (workspace).
#[derive(Debug)]
pub struct LivePlan<'p> {
    bufs: &'p mut [PlanBuf],
    nodes: usize,
    peak: usize,
    assigned: bool,
    /// A training step's plan: outputs may be read by the reverse pass
    /// ([`Self::read_back`]) and the tape records gradients under it.
    training: bool,
}

/// A placed plan as the tape reads it (a shared view, `Copy`).
#[derive(Clone, Copy, Debug)]
pub struct Schedule<'p> {
    bufs: &'p [PlanBuf],
    nodes: usize,
    peak: usize,
    training: bool,
}

impl<'p> LivePlan<'p> {
    /// Entries a plan of `nodes` nodes needs (an upper bound when `nodes`
    /// counts parameters too).
    pub fn buffers_for(nodes: usize) -> usize {
        nodes.saturating_mul(2)
    }

    /// An empty plan over `bufs` (room for `bufs.len() / 2` nodes).
    pub fn new(bufs: &'p mut [PlanBuf]) -> LivePlan<'p> {
        LivePlan {
            bufs,
            nodes: 0,
            peak: 0,
            assigned: false,
            training: false,
        }
    }

    /// An empty plan of a training step over `bufs`: a tape following it
    /// records gradients, and outputs live until the last forward or
    /// backward read of them.
    pub fn training(bufs: &'p mut [PlanBuf]) -> LivePlan<'p> {
        LivePlan { training: true, ..LivePlan::new(bufs) }
    }

    /// Whether this plans a training step ([`Self::training`]).
    pub fn is_training(&self) -> bool {
        self.training
    }

    /// Nodes recorded so far.
    pub fn nodes(&self) -> usize {
        self.nodes
    }

    /// Scratch f32 the step needs (after [`Self::assign`]).
    pub fn peak(&self) -> usize {
        self.peak
    }

    /// Sum of every buffer's length: what a bump allocator without reuse
    /// would need for the outputs (workspace counted once per node).
    pub fn total_len(&self) -> usize {
        self.bufs
            .iter()
            .take(2 * self.nodes)
            .fold(0usize, |a, b| a.saturating_add(b.len))
    }

    fn slot(&mut self, k: usize) -> Result<&mut PlanBuf, TapeError> {
        self.bufs.get_mut(k).ok_or(TapeError::PlanFull)
    }

    /// Records node `index` (the next one): its output and workspace length.
    pub fn record(
        &mut self,
        index: usize,
        out_len: usize,
        work_len: usize,
    ) -> Result<(), TapeError> {
        if index != self.nodes || self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        let i = u32::try_from(index).map_err(|_| TapeError::PlanFull)?;
        if i >= KEEP / 2 {
            return Err(TapeError::PlanFull);
        }
        *self.slot(2 * index)? = PlanBuf {
            len: out_len,
            first: i,
            last: i,
            off: 0,
            id: 2 * i,
            next: NONE,
            alias: 0,
            back: 0,
        };
        *self.slot(2 * index + 1)? = PlanBuf {
            len: work_len,
            first: i,
            last: i,
            off: 0,
            id: 2 * i + 1,
            next: NONE,
            alias: 0,
            back: 0,
        };
        self.nodes += 1;
        Ok(())
    }

    /// Node `reader` (the one being recorded, or later) reads node `index`'s output.
    pub fn read(&mut self, index: usize, reader: usize) -> Result<(), TapeError> {
        if index >= self.nodes || self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        let r = u32::try_from(reader).map_err(|_| TapeError::PlanFull)?;
        let b = self.slot(2 * index)?;
        if b.last != KEEP {
            b.last = b.last.max(r);
        }
        Ok(())
    }

    /// Node `reader`'s backward reads node `index`'s output (a training
    /// step: the value is kept into the reverse pass). The reverse pass is
    /// time `nodes .. 2 nodes` of the plan: node `j`'s backward runs at
    /// [`backward_time`]`(nodes, j)`, so [`Self::assign`] extends the
    /// output's lifetime to the backward of its lowest such reader.
    pub fn read_back(&mut self, index: usize, reader: usize) -> Result<(), TapeError> {
        if index >= self.nodes || reader < index || self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        let r = u32::try_from(reader).map_err(|_| TapeError::PlanFull)?.checked_add(1).ok_or(TapeError::PlanFull)?;
        let b = self.slot(2 * index)?;
        b.back = if b.back == 0 { r } else { b.back.min(r) };
        Ok(())
    }

    /// Node `index`'s output is read by the caller after the step.
    pub fn keep(&mut self, index: usize) -> Result<(), TapeError> {
        if index >= self.nodes || self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        self.slot(2 * index)?.last = KEEP;
        Ok(())
    }

    /// Node `index`'s output may be written over node `input`'s (an op
    /// that updates its input in place: `conv2d_onto` continues the sums its
    /// accumulator holds). [`Self::assign`] gives both one span when
    /// `index` is the input's last reader, and keeps them apart otherwise.
    /// Both outputs must have the same length.
    pub fn alias(&mut self, index: usize, input: usize) -> Result<(), TapeError> {
        if index >= self.nodes || input >= index || self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        let t = u32::try_from(2 * input + 1).map_err(|_| TapeError::PlanFull)?;
        let want = self.slot(2 * input)?.len;
        let b = self.slot(2 * index)?;
        if b.len != want {
            return Err(TapeError::PlanMismatch);
        }
        b.alias = t;
        Ok(())
    }

    /// Places every buffer (module docs) and returns the peak. O(n^2) in
    /// the buffers, run once at setup.
    pub fn assign(&mut self) -> Result<usize, TapeError> {
        if self.assigned {
            return Ok(self.peak);
        }
        let n = 2 * self.nodes;
        let nodes = self.nodes;
        let bufs = self.bufs.get_mut(..n).ok_or(TapeError::PlanFull)?;
        // Outputs the reverse pass reads live until their first reader's backward.
        for b in bufs.iter_mut().step_by(2) {
            if b.back != 0 && b.last != KEEP {
                b.last = b.last.max(backward_time(nodes, (b.back - 1) as usize)?);
            }
        }
        // An alias whose input dies where it is written takes the input's
        // span: the input's (root's) lifetime grows to cover it and the
        // alias is not placed on its own. Slots ascend, so a chain's root
        // is resolved before its members.
        for k in (0..n).step_by(2) {
            let b = *bufs.get(k).ok_or(TapeError::Internal)?;
            if b.alias == 0 {
                continue;
            }
            let t = (b.alias - 1) as usize;
            let input = *bufs.get(t).ok_or(TapeError::Internal)?;
            if input.last != b.first {
                bufs.get_mut(k).ok_or(TapeError::Internal)?.alias = 0;
                continue;
            }
            let mut root = t;
            while let Some(r) = bufs.get(root).filter(|r| r.alias != 0) {
                root = (r.alias - 1) as usize;
            }
            bufs.get_mut(root).ok_or(TapeError::Internal)?.last = b.last;
            bufs.get_mut(k).ok_or(TapeError::Internal)?.len = 0;
        }
        self.peak = place(bufs)?;
        for k in (0..n).step_by(2) {
            let b = *bufs.get(k).ok_or(TapeError::Internal)?;
            if b.alias != 0 {
                let t = *bufs.get((b.alias - 1) as usize).ok_or(TapeError::Internal)?;
                let slot = bufs.get_mut(k).ok_or(TapeError::Internal)?;
                slot.off = t.off;
                slot.len = t.len;
            }
        }
        self.assigned = true;
        Ok(self.peak)
    }

    /// Checks that no two buffers whose lifetimes meet overlap in memory
    /// (O(n^2); for tests and setup-time audits).
    pub fn verify(&self) -> Result<(), TapeError> {
        if !self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        verify(self.bufs.get(..2 * self.nodes).ok_or(TapeError::Internal)?, self.peak)
    }

    /// The placed plan for `Tape::set_plan` (`PlanMismatch` before `assign`).
    pub fn schedule(&self) -> Result<Schedule<'_>, TapeError> {
        if !self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        Ok(Schedule {
            bufs: self.bufs,
            nodes: self.nodes,
            peak: self.peak,
            training: self.training,
        })
    }

    /// The placed plan, for as long as its caller memory lives.
    pub fn into_schedule(self) -> Result<Schedule<'p>, TapeError> {
        if !self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        let bufs: &'p [PlanBuf] = self.bufs;
        Ok(Schedule {
            bufs,
            nodes: self.nodes,
            peak: self.peak,
            training: self.training,
        })
    }

    /// Buffer `k` (for reports and tests).
    pub fn buf(&self, k: usize) -> Option<&PlanBuf> {
        self.bufs.get(k).filter(|_| k < 2 * self.nodes)
    }
}

/// The plan time at which node `j`'s backward runs in a step of `nodes`
/// nodes: the forward pass is times `0 .. nodes`, the reverse pass runs
/// node `nodes - 1` first, at time `nodes`.
pub fn backward_time(nodes: usize, j: usize) -> Result<u32, TapeError> {
    let t = nodes.checked_mul(2).and_then(|t| t.checked_sub(1)).and_then(|t| t.checked_sub(j)).ok_or(TapeError::PlanMismatch)?;
    let t = u32::try_from(t).map_err(|_| TapeError::PlanFull)?;
    if t == KEEP {
        return Err(TapeError::PlanFull);
    }
    Ok(t)
}

/// The strategies [`place`] tries. Greedy placement is a heuristic: which
/// order and which choice of gap reach the lowest peak depends on the
/// graph (DepthNet's long-lived skip tensors against FlowNet's chains), so
/// every one is tried and the lowest peak kept (the earliest on a tie).
const STRATEGIES: [(Order, Fit); 6] = [
    (Order::Size, Fit::First),
    (Order::Size, Fit::Best),
    (Order::Area, Fit::First),
    (Order::Area, Fit::Best),
    (Order::Start, Fit::First),
    (Order::Start, Fit::Best),
];

#[derive(Clone, Copy)]
enum Order {
    /// Decreasing size (TensorFlow Lite Micro's greedy planner).
    Size,
    /// Decreasing size times lifetime.
    Area,
    /// Increasing first node, larger first among equals.
    Start,
}

/// Which free gap a buffer takes.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Fit {
    /// The lowest that is large enough.
    First,
    /// The smallest that is large enough (the lowest among equals).
    Best,
}

fn sort(bufs: &mut [PlanBuf], order: Order) {
    let area = |b: &PlanBuf| (b.len as u128) * (u128::from(b.last.min(KEEP - 1).saturating_sub(b.first)) + 1);
    match order {
        Order::Size => bufs.sort_unstable_by(|a, b| b.len.cmp(&a.len).then(a.first.cmp(&b.first)).then(a.id.cmp(&b.id))),
        Order::Area => bufs.sort_unstable_by(|a, b| area(b).cmp(&area(a)).then(b.len.cmp(&a.len)).then(a.id.cmp(&b.id))),
        Order::Start => bufs.sort_unstable_by(|a, b| a.first.cmp(&b.first).then(b.len.cmp(&a.len)).then(a.id.cmp(&b.id))),
    }
}

/// Buffers below this many f32 (64 KB) may be placed in a region of their
/// own above the others: a per-channel vector whose lifetime spans a
/// hand-over between large tensors otherwise takes the slot above all of
/// them (measured: DepthNet's batch-norm scales set its peak at 5.11 MB
/// where 4.4 MB are live).
const SMALL: usize = 1 << 14;

/// Greedy placement (module docs): each buffer, in the order of a
/// strategy, in a free gap of the buffers already placed whose lifetimes
/// meet its own; every [`STRATEGIES`] entry is tried, with and without
/// the small buffers ([`SMALL`]) in a region of their own, and the lowest
/// peak kept. Leaves `bufs` in slot order with their offsets and returns
/// the peak. Deterministic: the orders are total and ties go to the first.
fn place(bufs: &mut [PlanBuf]) -> Result<usize, TapeError> {
    let mut best: Option<(usize, usize, bool)> = None;
    for (k, &strategy) in STRATEGIES.iter().enumerate() {
        for split in [false, true] {
            let peak = place_with(bufs, strategy, split)?;
            if best.is_none_or(|(p, _, _)| peak < p) {
                best = Some((peak, k, split));
            }
        }
    }
    let (_, k, split) = best.ok_or(TapeError::Internal)?;
    let peak = place_with(bufs, *STRATEGIES.get(k).ok_or(TapeError::Internal)?, split)?;
    bufs.sort_unstable_by_key(|b| b.id);
    for b in bufs.iter_mut() {
        b.next = NONE;
        if b.len == 0 {
            b.off = 0;
        }
    }
    Ok(peak)
}

/// One strategy; with `split` the small buffers go above the others.
fn place_with(bufs: &mut [PlanBuf], (order, fit): (Order, Fit), split: bool) -> Result<usize, TapeError> {
    sort(bufs, order);
    if !split {
        return place_in_order(bufs, fit);
    }
    // A stable partition keeps the strategy's order within each part.
    let mut small = 0;
    for i in 0..bufs.len() {
        if bufs.get(i).is_some_and(|b| b.len < SMALL) {
            small += 1;
        } else if small > 0 {
            bufs.get_mut(i - small..=i).ok_or(TapeError::Internal)?.rotate_right(1);
        }
    }
    let (large, rest) = bufs.split_at_mut(bufs.len() - small);
    let base = place_in_order(large, fit)?;
    let top = place_in_order(rest, fit)?;
    for b in rest.iter_mut() {
        b.off = b.off.checked_add(base).ok_or(TapeError::PlanFull)?;
    }
    base.checked_add(top).ok_or(TapeError::PlanFull)
}

/// Places `bufs` in their current order and returns the peak.
fn place_in_order(bufs: &mut [PlanBuf], fit: Fit) -> Result<usize, TapeError> {
    let mut head = NONE;
    let mut peak = 0usize;
    for k in 0..bufs.len() {
        let Some(&b) = bufs.get(k) else {
            return Err(TapeError::Internal);
        };
        if b.len == 0 {
            continue;
        }
        // Walk the placed buffers in offset order, skipping those whose
        // lifetime does not meet this one: the gaps between the rest are
        // free for it; take the first (or the smallest) that fits, else the
        // end.
        let mut end = 0usize;
        let mut chosen: Option<(usize, usize)> = None;
        let mut at = head;
        while at != NONE {
            let p = *bufs.get(at as usize).ok_or(TapeError::Internal)?;
            let meets = p.first <= b.last && b.first <= p.last;
            if meets {
                if p.off >= end.checked_add(b.len).ok_or(TapeError::PlanFull)? {
                    let gap = p.off - end;
                    if chosen.is_none_or(|(_, g)| fit == Fit::Best && gap < g) {
                        chosen = Some((end, gap));
                    }
                    if fit == Fit::First {
                        break;
                    }
                }
                end = end.max(p.off.checked_add(p.len).ok_or(TapeError::PlanFull)?);
            }
            at = p.next;
        }
        let off = chosen.map_or(end, |(o, _)| o);
        // Insert into the offset-ordered list after the last buffer at or below `off`.
        let mut prev = NONE;
        let mut cur = head;
        while cur != NONE {
            let p = *bufs.get(cur as usize).ok_or(TapeError::Internal)?;
            if p.off > off {
                break;
            }
            prev = cur;
            cur = p.next;
        }
        let me = u32::try_from(k).map_err(|_| TapeError::PlanFull)?;
        let slot = bufs.get_mut(k).ok_or(TapeError::Internal)?;
        slot.off = off;
        slot.next = cur;
        if prev == NONE {
            head = me;
        } else {
            bufs.get_mut(prev as usize).ok_or(TapeError::Internal)?.next = me;
        }
        peak = peak.max(off.checked_add(b.len).ok_or(TapeError::PlanFull)?);
    }
    Ok(peak)
}

/// No two buffers whose lifetimes meet overlap, and all end below `peak`.
fn verify(bufs: &[PlanBuf], peak: usize) -> Result<(), TapeError> {
    for (i, a) in bufs.iter().enumerate() {
        if a.off.saturating_add(a.len) > peak {
            return Err(TapeError::Internal);
        }
        if a.alias != 0 {
            // Shares its input's span by design; the input's lifetime covers it.
            continue;
        }
        for b in bufs.iter().skip(i + 1).filter(|b| b.alias == 0) {
            let meets = a.first <= b.last && b.first <= a.last;
            let overlap = a.len > 0 && b.len > 0 && a.off < b.off + b.len && b.off < a.off + a.len;
            if meets && overlap {
                return Err(TapeError::Internal);
            }
        }
    }
    Ok(())
}

/// The gradient buffers of one reverse pass, placed by liveness.
///
/// Node `i`'s gradient is first written by the backward of its last
/// consumer (the highest index, the first to run in reverse) and last read
/// by its own backward; in forward indices its lifetime is therefore
/// `[i, last consumer]`, an interval like a forward output's, and the same
/// greedy rule places both. Two gradients that meet only at node `c` are
/// `c`'s own (read by its backward) and an input's (written by it): they
/// must not overlap, and the closed intervals say so. A gradient the
/// caller reads after the pass (an input made with a gradient) lives to
/// the end of the reverse pass, which is forward index 0: `[0, last
/// consumer]`.
///
/// Without this every gradient is kept to the end of the pass, so training
/// needs one buffer per activation on top of the activations themselves;
/// with it, the peak of gradients live at once (issue 15: most of them die
/// as soon as their node's backward has run). One entry per node, in
/// caller memory ([`GradPlan::buffers_for`]); nothing allocates.
#[derive(Debug)]
pub struct GradPlan<'p> {
    bufs: &'p mut [PlanBuf],
    nodes: usize,
    peak: usize,
    assigned: bool,
    /// Nodes of the last placement still in `bufs` (0: none), and its
    /// peak. A step that records the same lifetimes again (every frame of
    /// `ovo run` records one of two graphs) reuses it: placing is a pure
    /// function of the lifetimes, O(n^2), and took about 11 ms of a
    /// FlowNet + DepthNet adaptation step on the calling thread alone
    /// (docs/bench.md).
    placed: usize,
    placed_peak: usize,
}

impl<'p> GradPlan<'p> {
    /// Entries a reverse pass over `nodes` nodes needs.
    pub fn buffers_for(nodes: usize) -> usize {
        nodes
    }

    /// An empty plan over `bufs` (room for `bufs.len()` nodes).
    pub fn new(bufs: &'p mut [PlanBuf]) -> GradPlan<'p> {
        GradPlan { bufs, nodes: 0, peak: 0, assigned: false, placed: 0, placed_peak: 0 }
    }

    /// Forgets every node, to plan another pass in the same memory.
    pub fn clear(&mut self) {
        self.nodes = 0;
        self.peak = 0;
        self.assigned = false;
    }

    /// Nodes recorded so far.
    pub fn nodes(&self) -> usize {
        self.nodes
    }

    /// Gradient f32 the pass needs at once (after [`Self::assign`]).
    pub fn peak(&self) -> usize {
        self.peak
    }

    /// Sum of every gradient's length: what keeping them all would take.
    pub fn total_len(&self) -> usize {
        self.bufs.iter().take(self.nodes).fold(0usize, |a, b| a.saturating_add(b.len))
    }

    /// Records node `index` (the next one) with a gradient of `len` f32
    /// (0: the node needs none).
    pub fn record(&mut self, index: usize, len: usize) -> Result<(), TapeError> {
        if index != self.nodes || self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        let i = u32::try_from(index).map_err(|_| TapeError::PlanFull)?;
        if i == KEEP {
            return Err(TapeError::PlanFull);
        }
        let slot = self.bufs.get_mut(index).ok_or(TapeError::PlanFull)?;
        let fresh = PlanBuf { len, first: i, last: i, off: 0, id: i, next: NONE, alias: 0, back: 0 };
        if index < self.placed {
            // Keep the last placement's offset and, in fields a gradient
            // plan does not otherwise use, its lifetime, for `assign` to
            // compare with this step's. A length past u32 cannot be kept:
            // forget the placement.
            match u32::try_from(slot.len) {
                Ok(old_len) if old_len != NONE => *slot = PlanBuf { next: old_len, alias: slot.first, back: slot.last, off: slot.off, ..fresh },
                _ => {
                    self.placed = 0;
                    *slot = fresh;
                }
            }
        } else {
            *slot = fresh;
        }
        self.nodes += 1;
        Ok(())
    }

    /// The backward of node `by` adds into node `index`'s gradient.
    pub fn consumed(&mut self, index: usize, by: usize) -> Result<(), TapeError> {
        if index >= self.nodes || by < index || self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        let by = u32::try_from(by).map_err(|_| TapeError::PlanFull)?;
        let b = self.bufs.get_mut(index).ok_or(TapeError::PlanFull)?;
        b.last = b.last.max(by);
        Ok(())
    }

    /// Node `index`'s gradient is read by the caller after the pass.
    pub fn keep(&mut self, index: usize) -> Result<(), TapeError> {
        if index >= self.nodes || self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        self.bufs.get_mut(index).ok_or(TapeError::PlanFull)?.first = 0;
        Ok(())
    }

    /// Keeps the first `nodes` nodes only (those up to the loss).
    pub fn truncate(&mut self, nodes: usize) {
        if !self.assigned {
            self.nodes = self.nodes.min(nodes);
        }
    }

    /// Places every gradient and returns the peak. O(n^2) in the nodes.
    /// The last placement is reused when this step recorded the same
    /// nodes with the same lengths and lifetimes (the same inputs give
    /// `place` the same result, so this is only faster).
    pub fn assign(&mut self) -> Result<usize, TapeError> {
        if !self.assigned {
            let same = self.placed == self.nodes;
            let bufs = self.bufs.get_mut(..self.nodes).ok_or(TapeError::PlanFull)?;
            let same = same && bufs.iter().all(|b| usize::try_from(b.next).is_ok_and(|l| l == b.len) && b.alias == b.first && b.back == b.last);
            for b in bufs.iter_mut() {
                (b.next, b.alias, b.back) = (NONE, 0, 0);
            }
            self.peak = if same {
                self.placed_peak
            } else {
                self.placed = 0;
                let peak = place(bufs)?;
                (self.placed, self.placed_peak) = (self.nodes, peak);
                peak
            };
            self.assigned = true;
        }
        Ok(self.peak)
    }

    /// Node `index`'s gradient: offset in the gradient region, length, and
    /// the node whose backward writes it first (where it must be zeroed).
    pub fn grad(&self, index: usize) -> Option<(usize, usize, usize)> {
        let b = self.bufs.get(index).filter(|_| self.assigned && index < self.nodes)?;
        Some((b.off, b.len, b.last as usize))
    }

    /// Checks that no two gradients whose lifetimes meet overlap.
    pub fn verify(&self) -> Result<(), TapeError> {
        if !self.assigned {
            return Err(TapeError::PlanMismatch);
        }
        verify(self.bufs.get(..self.nodes).ok_or(TapeError::Internal)?, self.peak)
    }
}

impl<'p> Schedule<'p> {
    /// Nodes the plan covers (parameters not included).
    pub fn nodes(&self) -> usize {
        self.nodes
    }
    /// Scratch f32 the planned step needs.
    pub fn peak(&self) -> usize {
        self.peak
    }
    /// Whether this is a training step's plan ([`LivePlan::training`]).
    pub fn is_training(&self) -> bool {
        self.training
    }
    /// Output and workspace buffers of node `i`.
    pub(crate) fn node(&self, i: usize) -> Result<(PlanBuf, PlanBuf), TapeError> {
        if i >= self.nodes {
            return Err(TapeError::PlanMismatch);
        }
        let out = *self.bufs.get(2 * i).ok_or(TapeError::PlanMismatch)?;
        let work = *self.bufs.get(2 * i + 1).ok_or(TapeError::PlanMismatch)?;
        Ok((out, work))
    }
    /// Whether node `i`'s output may still be read while node `at` is recorded.
    pub(crate) fn live_at(&self, i: usize, at: usize) -> bool {
        match self.bufs.get(2 * i) {
            Some(b) if i < self.nodes => b.last == KEEP || (b.last as usize) >= at,
            _ => false,
        }
    }
    /// Whether node `i`'s output is written over its input's span
    /// ([`LivePlan::alias`] taken by `assign`).
    pub(crate) fn aliased(&self, i: usize) -> bool {
        matches!(self.bufs.get(2 * i), Some(b) if i < self.nodes && b.alias != 0)
    }
    /// Whether node `i`'s output is kept to the end of the step.
    pub(crate) fn kept(&self, i: usize) -> bool {
        matches!(self.bufs.get(2 * i), Some(b) if i < self.nodes && b.last == KEEP)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Pcg32;

    #[test]
    fn chain_reuses_two_buffers() {
        // x0 -> x1 -> x2 -> x3, each read once by the next: two live at a time.
        let mut bufs = [PlanBuf::default(); 8];
        let mut p = LivePlan::new(&mut bufs);
        for i in 0..4 {
            p.record(i, 100, 0).unwrap();
            if i > 0 {
                p.read(i - 1, i).unwrap();
            }
        }
        p.keep(3).unwrap();
        assert_eq!(p.assign().unwrap(), 200);
        p.verify().unwrap();
        assert_eq!(p.total_len(), 400);
    }

    #[test]
    fn random_graphs_never_overlap_live_buffers() {
        let mut rng = Pcg32::new(11, 0);
        for _ in 0..50 {
            let n = 1 + (rng.next_u32() % 60) as usize;
            let mut bufs = vec![PlanBuf::default(); 2 * n];
            let mut p = LivePlan::new(&mut bufs);
            let mut sum_live_max = 0;
            for i in 0..n {
                p.record(
                    i,
                    (rng.next_u32() % 50) as usize,
                    (rng.next_u32() % 3 * 7) as usize,
                )
                .unwrap();
                for _ in 0..2 {
                    if i > 0 {
                        let j = (rng.next_u32() as usize) % i;
                        p.read(j, i).unwrap();
                    }
                }
                if rng.next_u32().is_multiple_of(10) {
                    p.keep(i).unwrap();
                }
            }
            // Largest sum of buffers live at one node: a lower bound of any placement.
            for t in 0..n as u32 {
                let mut s = 0;
                for k in 0..2 * n {
                    let b = p.buf(k).unwrap();
                    if b.first <= t && t <= b.last {
                        s += b.len;
                    }
                }
                sum_live_max = sum_live_max.max(s);
            }
            let peak = p.assign().unwrap();
            p.verify().unwrap();
            assert!(peak >= sum_live_max);
            assert!(peak <= p.total_len());
        }
    }

    /// Random graphs: no two gradients whose lifetimes meet share memory,
    /// a kept gradient meets every earlier one, and the peak is at least
    /// the most gradient live at one node and at most their sum.
    #[test]
    fn random_gradient_plans_never_overlap_live_gradients() {
        let mut rng = Pcg32::new(12, 0);
        for _ in 0..50 {
            let n = 1 + (rng.next_u32() % 60) as usize;
            let mut bufs = vec![PlanBuf::default(); n];
            let mut g = GradPlan::new(&mut bufs);
            for i in 0..n {
                g.record(i, (rng.next_u32() % 50) as usize).unwrap();
                for _ in 0..2 {
                    if i > 0 {
                        let j = (rng.next_u32() as usize) % i;
                        g.consumed(j, i).unwrap();
                    }
                }
                if rng.next_u32().is_multiple_of(10) {
                    g.keep(i).unwrap();
                }
            }
            let mut most_live = 0;
            for t in 0..n {
                let live: usize = (0..n)
                    .map(|k| g.bufs[k])
                    .filter(|b| (b.first as usize) <= t && t <= b.last as usize)
                    .map(|b| b.len)
                    .sum();
                most_live = most_live.max(live);
            }
            let peak = g.assign().unwrap();
            g.verify().unwrap();
            assert!(peak >= most_live && peak <= g.total_len());
        }
    }

    /// One random gradient graph recorded on `g` (lengths, consumers, kept
    /// nodes from `seed`; `bump` lengthens node `bump.0` by `bump.1`;
    /// `longer` makes the last node consume node 0, so 0 lives longer).
    fn record_random(g: &mut GradPlan<'_>, n: usize, seed: u64, bump: (usize, usize), longer: bool) {
        let mut rng = Pcg32::new(seed, 1);
        g.clear();
        for i in 0..n {
            let len = (rng.next_u32() % 50) as usize + if i == bump.0 { bump.1 } else { 0 };
            g.record(i, len).unwrap();
            if i > 0 {
                let j = (rng.next_u32() as usize) % i;
                g.consumed(j, i).unwrap();
            }
            if rng.next_u32().is_multiple_of(7) {
                g.keep(i).unwrap();
            }
        }
        if longer {
            g.consumed(0, n - 1).unwrap();
        }
    }

    /// Every gradient's (offset, length, first writer) and the peak.
    fn placement(g: &mut GradPlan<'_>, n: usize) -> (usize, Vec<(usize, usize, usize)>) {
        let peak = g.assign().unwrap();
        g.verify().unwrap();
        (peak, (0..n).map(|i| g.grad(i).unwrap()).collect())
    }

    /// A step that records the graph of the last one reuses its placement,
    /// which must be the placement of a plan that never saw the last step;
    /// a step whose graph differs in one length is placed afresh.
    #[test]
    fn a_repeated_graph_reuses_its_placement_and_a_changed_one_does_not() {
        for seed in 0..20u64 {
            let n = 5 + (seed as usize * 7) % 50;
            let fresh = |bump: (usize, usize), longer: bool| {
                let mut bufs = vec![PlanBuf::default(); n];
                let mut g = GradPlan::new(&mut bufs);
                record_random(&mut g, n, seed, bump, longer);
                placement(&mut g, n)
            };
            let mut bufs = vec![PlanBuf::default(); n];
            let mut g = GradPlan::new(&mut bufs);
            record_random(&mut g, n, seed, (0, 0), false);
            let first = placement(&mut g, n);
            assert_eq!(first, fresh((0, 0), false));
            record_random(&mut g, n, seed, (0, 0), false);
            assert_eq!(g.placed, n, "the placement is kept between steps");
            assert_eq!(placement(&mut g, n), first, "seed {seed}: the same graph, the same placement");
            record_random(&mut g, n, seed, (0, 0), true);
            let longer = placement(&mut g, n);
            assert_eq!(longer, fresh((0, 0), true), "seed {seed}: a changed lifetime is placed as if new");
            let bump = (n / 2, 1000);
            record_random(&mut g, n, seed, bump, false);
            let changed = placement(&mut g, n);
            assert_eq!(changed, fresh(bump, false), "seed {seed}: a changed length is placed as if new");
            assert!(changed.0 >= 1000 && changed != first);
            // A shorter graph, then the first again.
            record_random(&mut g, n - 1, seed, (0, 0), false);
            g.truncate(n - 1);
            let _ = g.assign().unwrap();
            record_random(&mut g, n, seed, (0, 0), false);
            assert_eq!(placement(&mut g, n), first);
        }
    }

    #[test]
    fn a_gradient_read_by_no_later_node_lives_at_its_own_node_only() {
        let mut bufs = [PlanBuf::default(); 3];
        let mut g = GradPlan::new(&mut bufs);
        for i in 0..3 {
            g.record(i, 10).unwrap();
        }
        g.consumed(0, 1).unwrap();
        assert_eq!(g.consumed(2, 1), Err(TapeError::PlanMismatch), "a consumer comes after");
        // 0 lives over [0, 1], 1 over [1, 1], 2 over [2, 2]: 2 can reuse 0's span.
        assert_eq!(g.assign().unwrap(), 20);
        assert_eq!(g.grad(0).map(|b| b.2), Some(1));
        assert_eq!(g.grad(2).map(|b| b.2), Some(2));
    }

    #[test]
    fn misuse_is_an_error() {
        let mut bufs = [PlanBuf::default(); 4];
        let mut p = LivePlan::new(&mut bufs);
        assert_eq!(p.record(1, 1, 0), Err(TapeError::PlanMismatch));
        p.record(0, 1, 0).unwrap();
        p.record(1, 1, 0).unwrap();
        assert_eq!(p.record(2, 1, 0), Err(TapeError::PlanFull));
        assert_eq!(p.read(5, 1), Err(TapeError::PlanMismatch));
        assert!(p.schedule().is_err());
        p.assign().unwrap();
        assert_eq!(p.keep(0), Err(TapeError::PlanMismatch));
    }
}
