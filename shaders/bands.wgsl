// The bin pass: after each dispatch of the kernel, the lanes' samples it wrote to band_samples
// (record_bands in lanes.wgsl: sample s of the dispatch, lane i at s * stride + i, its glucose
// bucket in the low 16 bits and its insulin bucket in the high 16, NO_SAMPLE when the lane does
// not count) are added to the cohort's histograms in `bands`. Workgroup (x, s) counts lanes
// [x * bin_lanes, (x + 1) * bin_lanes) of sample s in workgroup memory, then adds each bucket it
// met to `bands` once: one global atomic add per bucket and workgroup, not one or two per lane
// and sample. Twin: the histogram half of backend::cpu's BlockRecorder::after (the same counts:
// integers, in any order). Two ways to count in workgroup memory, one entry point each
// (crates/gpu/src/backend/gpu/binning.rs picks one per adapter):
// - bands_private: each of BIN_ROWS invocations in a row of its own (16-bit counters, two
//   buckets per word), no atomics: for a software adapter, which runs a workgroup on one thread
//   and where every atomic, in workgroup memory too, is a locked instruction;
// - bands_shared: BIN_SHARED_WG invocations into one row of atomic counters, native on a GPU.
// The loops run the same number of times in every invocation of a workgroup (bounds from the
// dispatch and the workgroup id only), so the barrier is in uniform control flow.

var<workgroup> bin_rows: array<u32, BIN_ROWS * ROW_WORDS>;
var<workgroup> bin_counts: array<atomic<u32>, BAND_BUCKETS>;

// Where workgroup w's histogram is in `bands`: its cohort's, at sample s's time bin.
fn bin_base(w: vec3<u32>) -> u32 {
    let bin = (dispatch.next_sample + w.y) / max(dispatch.band_every, 1u);
    return (dispatch.cohort * dispatch.band_times + bin) * BAND_BUCKETS;
}

// Lane `first + k` of workgroup w's sample, NO_SAMPLE past its lanes (or the chunk's).
fn bin_sample(w: vec3<u32>, k: u32) -> u32 {
    let first = w.x * dispatch.bin_lanes;
    if k >= dispatch.bin_lanes || first + k >= dispatch.lane_count {
        return NO_SAMPLE;
    }
    return band_samples[w.y * dispatch.stride + first + k];
}

// Adds one to bucket b (glucose, or GLUCOSE_BUCKETS + the insulin bucket) of private row `row`.
fn count_private(row: u32, b: u32) {
    bin_rows[row + b / 2u] += 1u << ((b & 1u) * 16u);
}

@compute @workgroup_size(BIN_ROWS)
fn bands_private(@builtin(local_invocation_index) j: u32, @builtin(workgroup_id) w: vec3<u32>) {
    let row = j * ROW_WORDS;
    for (var t = 0u; t < (dispatch.bin_lanes + BIN_ROWS - 1u) / BIN_ROWS; t++) {
        let v = bin_sample(w, t * BIN_ROWS + j);
        if v != NO_SAMPLE {
            count_private(row, v & 0xffffu);
            count_private(row, GLUCOSE_BUCKETS + (v >> 16u));
        }
    }
    workgroupBarrier();
    // a bucket's count in the workgroup is at most bin_lanes < 2^16: the rows' words add
    // without a carry from one bucket into the other
    let base = bin_base(w);
    for (var word = j; word < ROW_WORDS; word += BIN_ROWS) {
        var sum = 0u;
        for (var r = 0u; r < BIN_ROWS; r++) {
            sum += bin_rows[r * ROW_WORDS + word];
        }
        let lo = sum & 0xffffu;
        let hi = sum >> 16u;
        if lo != 0u {
            atomicAdd(&bands[base + 2u * word], lo);
        }
        // (the last word's high half is past the last bucket and stays 0)
        if hi != 0u {
            atomicAdd(&bands[base + 2u * word + 1u], hi);
        }
    }
}

@compute @workgroup_size(BIN_SHARED_WG)
fn bands_shared(@builtin(local_invocation_index) j: u32, @builtin(workgroup_id) w: vec3<u32>) {
    for (var t = 0u; t < (dispatch.bin_lanes + BIN_SHARED_WG - 1u) / BIN_SHARED_WG; t++) {
        let v = bin_sample(w, t * BIN_SHARED_WG + j);
        if v != NO_SAMPLE {
            atomicAdd(&bin_counts[v & 0xffffu], 1u);
            atomicAdd(&bin_counts[GLUCOSE_BUCKETS + (v >> 16u)], 1u);
        }
    }
    workgroupBarrier();
    let base = bin_base(w);
    for (var b = j; b < BAND_BUCKETS; b += BIN_SHARED_WG) {
        let n = atomicLoad(&bin_counts[b]);
        if n != 0u {
            atomicAdd(&bands[base + b], n);
        }
    }
}
