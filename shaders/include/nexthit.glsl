// nexthit.glsl: exact next-hit, the correct form of "trace again from the
// last hit" (Embree's next_hit tutorial, on the GPU). Hit k + 1 is the
// smallest hit strictly after hit k in the library's order (t, inst, geom,
// prim), found by a closest-hit search that accepts only such candidates
// (PHASE_CLOSEST: tmax shrinks as it goes), then a search of the window
// t +- merge_eps around its t that ignores everything (PHASE_TIES): the
// driver drops candidates at t equal to the committed t, and its f32 box
// tests may cull a triangle a few ulps inside tmax (seen on lavapipe with
// coincident faces of different instances), so a one-ulp window is not
// enough. No hit is skipped or repeated, even at identical t. Needs
// insert.glsl (same_crossing).

#define PHASE_CLOSEST 0u
#define PHASE_TIES 1u

struct NextState {
    Hit last;        // the previous hit (or before_all())
    Hit best;        // the smallest candidate after `last` so far
    uint phase;
    uint candidates;
    uint ray;
    uint count;      // hits stored so far (slots 0 .. count-1, in order)
};

Hit no_hit() {
    Hit h;
    h.t = 1.0 / 0.0;
    h.key = 0xffffffffu;
    h.prim = 0xffffffffu;
    h.geom = 0xffffffffu;
    h.inst = 0xffffffffu;
#ifdef BARY_ON
    h.bary = vec2(0.0);
#endif
    return h;
}

Hit before_all() {
    Hit h = no_hit();
    h.t = -1.0 / 0.0;
    return h;
}

// After the last hit in the library's order, and not another report of a
// crossing already returned (a shared edge or vertex, when merging): the
// stored hits within merge_eps before it, which other surfaces' hits may
// separate from it.
bool after_last(NextState p, Hit h) {
    if (!hit_less(p.last, h)) return false;
    if ((pc.flags & FLAG_MERGE) == 0u) return true;
    for (int k = int(p.count) - 1; k >= 0; k--) {
        Hit e = load_hit(slot_of(p.ray, uint(k)));
        if (e.t < h.t - pc.merge_eps) break;
        if (same_crossing(p.ray, e, h)) return false;
    }
    return true;
}

// Offers a candidate; true when the closest phase should accept it.
bool next_candidate(inout NextState p, Hit h) {
    p.candidates++;
    if (!hit_less(h, p.best) || !after_last(p, h)) return false;
    p.best = h;
    return p.phase == PHASE_CLOSEST;
}

// Half-width of the tie window: the scene's f32 tolerance, at least 4 ulps.
float tie_window(float t) { return max(pc.merge_eps, 4.0 * abs(t) * 1.1920929e-7); }
