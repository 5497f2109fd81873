//! Keys along a space-filling curve: the order in which the points of a file are written.

/// Maps world coordinates to keys along a space-filling curve. Hilbert rather than Morton
/// order: consecutive Hilbert cells are neighbours, so a run of points (a row group) covers one
/// compact region instead of pieces joined by the Z-curve's long jumps, and its min/max
/// statistics stay tight. Order within a cell is arbitrary; row groups hold thousands of
/// cells, so finer cells would cost key time and gain nothing.
#[derive(Debug, Clone, Copy)]
pub struct CurveGrid {
    origin: [f64; 3],
    inv_cell_m: f64,
    bits: u32,
}

impl CurveGrid {
    /// 2^10 cells along the longest side of a box that holds the points (from the file's
    /// header), or None for a box that is not finite.
    pub fn over(min: [f64; 3], max: [f64; 3]) -> Option<CurveGrid> {
        const BITS: u32 = 10;
        let finite = (0..3).all(|i| min[i].is_finite() && max[i].is_finite() && max[i] >= min[i]);
        if !finite {
            return None;
        }
        let extent = (0..3).map(|i| max[i] - min[i]).fold(0.0, f64::max);
        // A margin: header bounds are rounded.
        let side = (extent * 1.04).max(1e-3);
        let pad = side * 0.02;
        Some(CurveGrid {
            origin: [min[0] - pad, min[1] - pad, min[2] - pad],
            inv_cell_m: (1u64 << BITS) as f64 / side,
            bits: BITS,
        })
    }

    /// 51.2 cm cells, 2^14 along each axis (8.4 km) centred on a point near the data, for
    /// files whose extent is not known. (At most 15 levels: keys fit in 45 bits, which the
    /// run sort, `block::sort_rows`, relies on.)
    pub fn around(anchor: [f64; 3]) -> CurveGrid {
        const BITS: u32 = 14;
        const CELL_M: f64 = 0.512;
        let half = (1u64 << (BITS - 1)) as f64 * CELL_M;
        CurveGrid {
            origin: [anchor[0] - half, anchor[1] - half, anchor[2] - half],
            inv_cell_m: 1.0 / CELL_M,
            bits: BITS,
        }
    }

    #[inline]
    fn cell(&self, p: [f64; 3]) -> [u32; 3] {
        let max = ((1u64 << self.bits) - 1) as f64;
        // Points beyond the grid share its edge cells: order degrades there, nothing is lost.
        // (Clamped to be non-negative first, the cast truncates as floor would.)
        let q = |i: usize| ((p[i] - self.origin[i]) * self.inv_cell_m).clamp(0.0, max) as u32;
        [q(0), q(1), q(2)]
    }

    /// One point's key: the reference the streaming [`Keys`] is tested against.
    #[cfg(test)]
    pub fn key(&self, p: [f64; 3]) -> u64 {
        hilbert_by_table(self.cell(p), self.bits)
    }

    /// Keys for a stream of points (see [`Keys`]).
    pub fn keys(&self) -> Keys {
        Keys {
            grid: *self,
            last: None,
            steps: [(0, 0); MAX_STEPS + 1],
        }
    }
}

/// Two-level steps of the deepest grid (15 levels).
const MAX_STEPS: usize = 8;

/// Keys of consecutive points. A scanner records neighbours one after another, whose cells
/// share their upper levels: the curve's state after the shared levels is kept from the last
/// point, and only the levels below are looked up (the same keys as [`CurveGrid::key`]).
pub struct Keys {
    grid: CurveGrid,
    last: Option<([u32; 3], u64)>,
    /// (state, key so far) before each two-level step of the last point.
    steps: [(u16, u64); MAX_STEPS + 1],
}

impl Keys {
    #[inline]
    pub fn key(&mut self, p: [f64; 3]) -> u64 {
        let x = self.grid.cell(p);
        let bits = self.grid.bits;
        let first = match self.last {
            Some((c, key)) => {
                let differ = (c[0] ^ x[0]) | (c[1] ^ x[1]) | (c[2] ^ x[2]);
                if differ == 0 {
                    return key;
                }
                // Levels above the highest differing bit are shared.
                let shared = bits - (32 - differ.leading_zeros());
                (shared / 2) as usize
            }
            None => 0,
        };
        let pairs = hilbert_pair_table();
        let octant = |level: u32| {
            (((x[0] >> level) & 1) << 2 | ((x[1] >> level) & 1) << 1 | ((x[2] >> level) & 1))
                as usize
        };
        let (state, mut key) = self.steps[first];
        let mut state = state as usize;
        let mut step = first;
        let mut level = bits - 2 * first as u32;
        while level >= 2 {
            level -= 2;
            let e = pairs[state][octant(level + 1) << 3 | octant(level)];
            key = key << 6 | (e & 63) as u64;
            state = (e >> 6) as usize;
            step += 1;
            self.steps[step] = (state as u16, key);
        }
        if level == 1 {
            let (digit, _) = hilbert_table()[state][octant(0)];
            key = key << 3 | digit as u64;
        }
        self.last = Some((x, key));
        key
    }
}

/// The Hilbert index of a cell of a 2^bits grid (J. Skilling, "Programming the Hilbert curve",
/// AIP Conf. Proc. 707, 2004: axes to transposed form, then bit interleaving).
#[inline]
fn hilbert3<const BITS: u32>(mut x: [u32; 3]) -> u64 {
    let m = 1u32 << (BITS - 1);
    let mut q = m;
    // Branchy on purpose: neighbouring points share their high bits, so the branches are
    // well predicted (a branch-free version measured slower).
    while q > 1 {
        let p = q - 1;
        for i in 0..3 {
            if x[i] & q != 0 {
                x[0] ^= p;
            } else {
                let t = (x[0] ^ x[i]) & p;
                x[0] ^= t;
                x[i] ^= t;
            }
        }
        q >>= 1;
    }
    x[1] ^= x[0];
    x[2] ^= x[1];
    let mut t = 0;
    let mut q = m;
    while q > 1 {
        if x[2] & q != 0 {
            t ^= q - 1;
        }
        q >>= 1;
    }
    for v in &mut x {
        *v ^= t;
    }
    spread(x[0] as u64) << 2 | spread(x[1] as u64) << 1 | spread(x[2] as u64)
}

/// The Hilbert curve as a state machine: in state `s`, the cell's octant at the next level
/// gives the key's next 3 bits and the next state. Table lookups instead of Skilling's
/// per-axis loop, two levels per lookup (the lookups form a chain: fewer is faster); the
/// tables are derived from [`hilbert3`] (see `hilbert_table`).
#[cfg(test)]
fn hilbert_by_table(x: [u32; 3], bits: u32) -> u64 {
    let pairs = hilbert_pair_table();
    let octant = |level: u32| {
        (((x[0] >> level) & 1) << 2 | ((x[1] >> level) & 1) << 1 | ((x[2] >> level) & 1)) as usize
    };
    let (mut state, mut key) = (0usize, 0u64);
    let mut level = bits;
    while level >= 2 {
        level -= 2;
        let e = pairs[state][octant(level + 1) << 3 | octant(level)];
        key = key << 6 | (e & 63) as u64;
        state = (e >> 6) as usize;
    }
    if level == 1 {
        let (digit, _) = hilbert_table()[state][octant(0)];
        key = key << 3 | digit as u64;
    }
    key
}

/// Two levels of [`hilbert_table`] at once: per state and pair of octants (upper << 3 |
/// lower), the 6 key bits and the next state as `digits | state << 6`.
fn hilbert_pair_table() -> &'static [[u16; 64]] {
    static TABLE: std::sync::OnceLock<Vec<[u16; 64]>> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        let one = hilbert_table();
        one.iter()
            .map(|row| {
                std::array::from_fn(|i| {
                    let (d1, s1) = row[i >> 3];
                    let (d2, s2) = one[s1 as usize][i & 7];
                    (d1 as u16) << 3 | d2 as u16 | (s2 as u16) << 6
                })
            })
            .collect()
    })
}

/// (digit, next state) per state and octant (octant = x bit << 2 | y bit << 1 | z bit).
type HilbertTable = Vec<[(u8, u8); 8]>;

/// Derives the state table from Skilling's algorithm: a state is identified by the order in
/// which it visits its 8 octants, found by evaluating [`hilbert3`] on cells along a witness
/// path; states are explored breadth first until no new one appears.
fn hilbert_table() -> &'static HilbertTable {
    static TABLE: std::sync::OnceLock<HilbertTable> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        const DEPTH: u32 = 10;
        // The cell at the end of `path` (octants from the top), then `octant` one level down,
        // padded with zeros to DEPTH levels.
        let cell = |path: &[usize], octant: usize| -> [u32; 3] {
            let mut c = [0u32; 3];
            for (level, &o) in path.iter().chain(std::iter::once(&octant)).enumerate() {
                let shift = DEPTH - 1 - level as u32;
                c[0] |= ((o >> 2) as u32 & 1) << shift;
                c[1] |= ((o >> 1) as u32 & 1) << shift;
                c[2] |= (o as u32 & 1) << shift;
            }
            c
        };
        // The digit of each octant at depth len(path) + 1 below `path`.
        let order = |path: &[usize]| -> [u8; 8] {
            let shift = 3 * (DEPTH - 1 - path.len() as u32);
            std::array::from_fn(|o| ((hilbert3::<DEPTH>(cell(path, o)) >> shift) & 7) as u8)
        };
        let mut states: Vec<([u8; 8], Vec<usize>)> = vec![(order(&[]), vec![])];
        let mut table: HilbertTable = vec![];
        let mut i = 0;
        while i < states.len() {
            let path = states[i].1.clone();
            let digits = states[i].0;
            let mut row = [(0u8, 0u8); 8];
            for o in 0..8 {
                let mut child = path.clone();
                child.push(o);
                let key = order(&child);
                let next = match states.iter().position(|s| s.0 == key) {
                    Some(n) => n,
                    None => {
                        states.push((key, child));
                        states.len() - 1
                    }
                };
                row[o] = (digits[o], next as u8);
            }
            table.push(row);
            i += 1;
            assert!(
                path.len() + 2 < DEPTH as usize,
                "the Hilbert state table did not close"
            );
        }
        table
    })
}

/// Spreads the low 21 bits of `v` to every third bit.
fn spread(v: u64) -> u64 {
    let mut x = v & 0x1f_ffff;
    x = (x | x << 32) & 0x001f_0000_0000_ffff;
    x = (x | x << 16) & 0x001f_0000_ff00_00ff;
    x = (x | x << 8) & 0x100f_00f0_0f00_f00f;
    x = (x | x << 4) & 0x10c3_0c30_c30c_30c3;
    x = (x | x << 2) & 0x1249_2492_4924_9249;
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The state tables are derived from `hilbert3`, so comparing the two only checks the
    /// derivation; this checks the tables on their own against what makes a Hilbert curve:
    /// on a 2^bits grid the keys are each of 0..8^bits once, starting at the origin, and
    /// consecutive keys are face neighbours — for an even depth (pairs of levels only) and an
    /// odd one (a single-level step at the end).
    #[test]
    fn the_tables_alone_give_a_continuous_curve_through_every_cell() {
        for bits in [5u32, 6] {
            let n = 1u32 << bits;
            let mut cell_of = vec![[u32::MAX; 3]; 1 << (3 * bits)];
            for x in 0..n {
                for y in 0..n {
                    for z in 0..n {
                        let k = hilbert_by_table([x, y, z], bits) as usize;
                        assert_eq!(cell_of[k][0], u32::MAX, "key {k} given twice");
                        cell_of[k] = [x, y, z];
                    }
                }
            }
            assert_eq!(cell_of[0], [0, 0, 0]);
            for w in cell_of.windows(2) {
                let d: u32 = (0..3).map(|a| w[0][a].abs_diff(w[1][a])).sum();
                assert_eq!(d, 1, "{bits} bits: {:?} -> {:?}", w[0], w[1]);
            }
        }
    }

    #[test]
    fn hilbert_order_visits_neighbours() {
        assert_eq!(spread(0b101), 0b1_000_001);
        // Every cell of an 8x8x8 grid once, each step to a face neighbour.
        let mut cells: Vec<(u64, [u32; 3])> = (0..512u32)
            .map(|i| {
                let c = [i & 7, (i >> 3) & 7, i >> 6];
                (hilbert3::<3>(c), c)
            })
            .collect();
        cells.sort();
        assert!(cells.iter().enumerate().all(|(i, (k, _))| *k == i as u64));
        for w in cells.windows(2) {
            let d: u32 = (0..3).map(|a| w[0].1[a].abs_diff(w[1].1[a])).sum();
            assert_eq!(d, 1, "{:?} -> {:?}", w[0], w[1]);
        }
        // The state table gives Skilling's keys exactly.
        let mut seed = 12345u64;
        for _ in 0..20_000 {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let c = [
                (seed >> 16) as u32 & 0xffff,
                (seed >> 32) as u32 & 0xffff,
                (seed >> 48) as u32,
            ];
            assert_eq!(hilbert_by_table(c, 16), hilbert3::<16>(c), "{c:?}");
            let c10 = [c[0] & 1023, c[1] & 1023, c[2] & 1023];
            assert_eq!(hilbert_by_table(c10, 10), hilbert3::<10>(c10), "{c10:?}");
            // An odd number of levels ends with a single-level step.
            let c9 = [c[0] & 511, c[1] & 511, c[2] & 511];
            assert_eq!(hilbert_by_table(c9, 9), hilbert3::<9>(c9), "{c9:?}");
        }
        // Keys of a stream equal the keys one at a time, for every grid depth: a walk with
        // small steps (shared upper levels) and jumps (none shared).
        for (bits, grid) in [
            (10, CurveGrid::over([0.0; 3], [10.0, 5.0, 2.0]).unwrap()),
            (14, CurveGrid::around([0.0; 3])),
        ] {
            assert_eq!(grid.bits, bits);
            let mut keys = grid.keys();
            let mut p = [1.0, 1.0, 1.0];
            for i in 0..20_000 {
                seed = seed
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                let r = |k: u32| ((seed >> k) & 0xffff) as f64 / 65536.0 - 0.5;
                let step = if i % 97 == 0 { 8.0 } else { 0.02 };
                p = [p[0] + step * r(0), p[1] + step * r(16), p[2] + step * r(32)];
                assert_eq!(keys.key(p), grid.key(p), "{p:?}");
            }
        }
        // Far points are clamped, not wrapped.
        let g = CurveGrid::around([0.0; 3]);
        assert_eq!(g.key([-1e9, -1e9, -1e9]), 0);
        assert_eq!(g.key([1e9, 1e9, 1e9]), g.key([1e12, 1e12, 1e12]));
        let g = CurveGrid::over([0.0; 3], [10.0, 5.0, 2.0]).unwrap();
        assert_eq!(g.key([-1.0, -1.0, -1.0]), 0);
        assert_ne!(g.key([1.0, 1.0, 1.0]), g.key([9.0, 1.0, 1.0]));
        assert!(CurveGrid::over([0.0; 3], [f64::NAN, 1.0, 1.0]).is_none());
    }
}
