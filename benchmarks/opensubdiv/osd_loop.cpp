// osd_loop.cpp -- OpenSubdiv 3.5 reference oracle / speed baseline for loopdiff.
//
// Usage:  osd_loop INPUT_FILE OUTPUT_FILE
//
// The program reads a triangle mesh plus a list of (base face, u, v) query
// points from a small binary file, builds an adaptively refined Loop
// PatchTable with OpenSubdiv's Far API and writes limit positions and
// derivatives (plus per-point patch information) to a binary output file.
//
// Why a binary file format instead of text: the oracle must handle ~1e6
// points; text formatting/parsing would dominate the run time and lose
// precision.  All values are little-endian raw int32 / float64 arrays.
//
// ---------------------------------------------------------------------------
// INPUT  (all sections contiguous, no padding)
//   char[8]   magic "LDOSDIN1"
//   int32[16] header:
//       [0] version (=1)
//       [1] mode: 0 = evaluate, 1 = timing, 2 = uniform-refinement limit check,
//                 3 = uniform-refinement positions (the refined vertices themselves)
//       [2] V  number of vertices         [3] F  number of triangles
//       [4] P  number of query points     [5] NE number of crease edges
//       [6] NC number of sharp corners
//       [7] boundary: 0 = VTX_BOUNDARY_EDGE_ONLY, 1 = EDGE_AND_CORNER, 2 = NONE
//       [8] adaptive isolation level (1..10)
//       [9] derivatives: 0 = positions, 1 = + first, 2 = + second
//      [10] timing repeats (mode 1)
//      [11] end cap: 0 = GREGORY_BASIS (default, best for Loop), 1 = BSPLINE_BASIS,
//                    2 = BILINEAR_BASIS
//      [12] useInfSharpPatch (0/1)
//      [13] generateLegacySharpCornerPatches (0/1)
//      [14] uniform level (modes 2, 3)
//      [15] reserved
//   float64[V*3] vertices        int32[F*3] faces
//   int32[P]     face ids        float64[P*2] (u, v)
//   int32[NE*2]  crease edges    float64[NE]  crease sharpness
//   int32[NC]    corner vertices float64[NC]  corner sharpness
//
// OUTPUT
//   char[8]   magic "LDOSDOU1"
//   int32[16] header:
//       [0] version (=1)   [1] status (0 = ok)   [2] P   [3] derivatives
//       [4] number of patches          [5] number of local (end-cap) points
//       [6] refined vertices (all levels, without local points)
//       [7] refiner max level          [8] number of patch arrays (NA)
//       [9] number of timing repeats (NT)
//      [10] N uniform check points (modes 2, 3)
//      [11] points for which no patch was found
//   float64[8]: [0] setup seconds, [1] median seconds per evaluation call,
//               [2] min seconds per call
//   int32[NA*2]  (patch type, patch count) per patch array
//   float64[NT]  individual timings (mode 1)
//   mode 0 only:
//     float64[P*3] position, and if derivatives >= 1: du, dv,
//                  and if derivatives >= 2: duu, duv, dvv
//     int32[P] patch type (Far::PatchDescriptor::Type), int32[P] patch depth,
//     int32[P] triangle rotated flag, int32[P] PatchParam::IsRegular(),
//     int32[P] PatchParam boundary mask, int32[P] patch index,
//     int32[P] exact flag (regular LOOP patch without unresolved sharpness)
//   modes 2 and 3 only:
//     int32[N] base face, float64[N*2] (u, v), float64[N*3] exact limit position (mode 2)
//     or position of the refined vertex itself (mode 3)
// ---------------------------------------------------------------------------

#include <opensubdiv/far/topologyDescriptor.h>
#include <opensubdiv/far/primvarRefiner.h>
#include <opensubdiv/far/patchTableFactory.h>
#include <opensubdiv/far/patchTable.h>
#include <opensubdiv/far/patchMap.h>
#include <opensubdiv/far/stencilTable.h>
#include <opensubdiv/far/error.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <map>
#include <set>
#include <stdexcept>
#include <string>
#include <vector>

using namespace OpenSubdiv;
typedef Far::PatchDescriptor PD;

// ---------------------------------------------------------------------------
// Small helpers
// ---------------------------------------------------------------------------

static void fail(const std::string &msg) { throw std::runtime_error(msg); }

// A 3D point type usable by Far::PrimvarRefiner (needs Clear + AddWithWeight).
struct Point3 {
    double x, y, z;
    void Clear(void * = 0) { x = y = z = 0.0; }
    void AddWithWeight(Point3 const &s, double w) {
        x += w * s.x; y += w * s.y; z += w * s.z;
    }
};

struct Reader {
    FILE *f;
    explicit Reader(const char *path) : f(std::fopen(path, "rb")) {
        if (!f) fail(std::string("cannot open input file ") + path);
    }
    ~Reader() { if (f) std::fclose(f); }
    template <class T> void read(T *dst, size_t n) {
        if (n && std::fread(dst, sizeof(T), n, f) != n) fail("input file truncated");
    }
};

struct Writer {
    FILE *f;
    explicit Writer(const char *path) : f(std::fopen(path, "wb")) {
        if (!f) fail(std::string("cannot open output file ") + path);
    }
    ~Writer() { if (f) std::fclose(f); }
    template <class T> void write(T const *src, size_t n) {
        if (n && std::fwrite(src, sizeof(T), n, f) != n) fail("write to output failed");
    }
};

static double now() {
    return std::chrono::duration<double>(
        std::chrono::steady_clock::now().time_since_epoch()).count();
}

// OpenSubdiv reports topology problems through a callback; turn them into
// exceptions so Python sees a clear error instead of garbage output.
static std::string g_osdError;
static void osdErrorCallback(Far::ErrorType, const char *message) {
    g_osdError += message;
    g_osdError += "\n";
}

// ---------------------------------------------------------------------------
// Input
// ---------------------------------------------------------------------------

struct Input {
    int32_t hdr[16];
    std::vector<double> verts;          // V*3
    std::vector<int32_t> faces;         // F*3
    std::vector<int32_t> faceIds;       // P
    std::vector<double> uv;             // P*2
    std::vector<int32_t> creaseEdges;   // NE*2
    std::vector<float> creaseSharp;     // NE  (OpenSubdiv stores sharpness as float)
    std::vector<int32_t> corners;       // NC
    std::vector<float> cornerSharp;     // NC

    int V() const { return hdr[2]; }
    int F() const { return hdr[3]; }
    int P() const { return hdr[4]; }
    int mode() const { return hdr[1]; }
};

static void readInput(const char *path, Input &in) {
    Reader r(path);
    char magic[8];
    r.read(magic, 8);
    if (std::memcmp(magic, "LDOSDIN1", 8) != 0) fail("bad input magic");
    r.read(in.hdr, 16);
    if (in.hdr[0] != 1) fail("unsupported input version");
    int V = in.hdr[2], F = in.hdr[3], P = in.hdr[4], NE = in.hdr[5], NC = in.hdr[6];
    if (V <= 0 || F <= 0 || P < 0 || NE < 0 || NC < 0) fail("bad sizes in header");
    in.verts.resize((size_t)V * 3);   r.read(in.verts.data(), in.verts.size());
    in.faces.resize((size_t)F * 3);   r.read(in.faces.data(), in.faces.size());
    in.faceIds.resize(P);             r.read(in.faceIds.data(), in.faceIds.size());
    in.uv.resize((size_t)P * 2);      r.read(in.uv.data(), in.uv.size());
    in.creaseEdges.resize((size_t)NE * 2); r.read(in.creaseEdges.data(), in.creaseEdges.size());
    std::vector<double> tmp(NE);      r.read(tmp.data(), tmp.size());
    in.creaseSharp.assign(tmp.begin(), tmp.end());
    in.corners.resize(NC);            r.read(in.corners.data(), in.corners.size());
    tmp.resize(NC);                   r.read(tmp.data(), tmp.size());
    in.cornerSharp.assign(tmp.begin(), tmp.end());

    for (int32_t i : in.faces)       if (i < 0 || i >= V) fail("face vertex index out of range");
    for (int32_t i : in.creaseEdges) if (i < 0 || i >= V) fail("crease vertex index out of range");
    for (int32_t i : in.corners)     if (i < 0 || i >= V) fail("corner vertex index out of range");
    for (int p = 0; p < P; ++p) {
        if (in.faceIds[p] < 0 || in.faceIds[p] >= F) fail("face id out of range");
        double u = in.uv[2 * p], v = in.uv[2 * p + 1];
        // PatchMap::FindPatch asserts on u,v outside [0,1]; the triangle
        // domain is u,v >= 0, u+v <= 1 (a little slack for round-off).
        if (!(u >= 0.0 && v >= 0.0 && u <= 1.0 && v <= 1.0 && u + v <= 1.0 + 1e-9))
            fail("uv outside the triangle domain u>=0, v>=0, u+v<=1");
    }
}

// ---------------------------------------------------------------------------
// Topology refiner
// ---------------------------------------------------------------------------

static Far::TopologyRefiner *createRefiner(Input const &in) {
    // Loop requires triangles; every face gets 3 vertices.
    static std::vector<int> vertsPerFace;
    vertsPerFace.assign(in.F(), 3);

    Far::TopologyDescriptor desc;
    desc.numVertices = in.V();
    desc.numFaces = in.F();
    desc.numVertsPerFace = vertsPerFace.data();
    desc.vertIndicesPerFace = in.faces.data();
    desc.numCreases = in.hdr[5];
    desc.creaseVertexIndexPairs = in.creaseEdges.empty() ? 0 : in.creaseEdges.data();
    desc.creaseWeights = in.creaseSharp.empty() ? 0 : in.creaseSharp.data();
    desc.numCorners = in.hdr[6];
    desc.cornerVertexIndices = in.corners.empty() ? 0 : in.corners.data();
    desc.cornerWeights = in.cornerSharp.empty() ? 0 : in.cornerSharp.data();

    Sdc::Options sdcOpts;
    switch (in.hdr[7]) {
        case 0: sdcOpts.SetVtxBoundaryInterpolation(Sdc::Options::VTX_BOUNDARY_EDGE_ONLY); break;
        case 1: sdcOpts.SetVtxBoundaryInterpolation(Sdc::Options::VTX_BOUNDARY_EDGE_AND_CORNER); break;
        case 2: sdcOpts.SetVtxBoundaryInterpolation(Sdc::Options::VTX_BOUNDARY_NONE); break;
        default: fail("bad boundary option");
    }
    // Face-varying data is not used; the setting is irrelevant.
    sdcOpts.SetFVarLinearInterpolation(Sdc::Options::FVAR_LINEAR_ALL);

    typedef Far::TopologyRefinerFactory<Far::TopologyDescriptor> Factory;
    Far::TopologyRefiner *refiner =
        Factory::Create(desc, Factory::Options(Sdc::SCHEME_LOOP, sdcOpts));
    if (!refiner) fail("TopologyRefinerFactory failed: " + g_osdError);
    return refiner;
}

// Interpolate the control points through all refinement levels of 'refiner'.
// The result holds the vertices of every level concatenated (base level
// first), which is exactly the index space used by adaptive PatchTables.
static void interpolateAllLevels(Far::TopologyRefiner const &refiner,
                                 std::vector<double> const &baseVerts,
                                 std::vector<Point3> &all, int extra) {
    all.resize((size_t)refiner.GetNumVerticesTotal() + extra);
    int nBase = refiner.GetLevel(0).GetNumVertices();
    for (int i = 0; i < nBase; ++i)
        all[i] = Point3{baseVerts[3 * i], baseVerts[3 * i + 1], baseVerts[3 * i + 2]};
    Far::PrimvarRefinerReal<double> primvar(refiner);
    Point3 *src = all.data();
    for (int level = 1; level <= refiner.GetMaxLevel(); ++level) {
        Point3 *dst = src + refiner.GetLevel(level - 1).GetNumVertices();
        primvar.Interpolate(level, src, dst);
        src = dst;
    }
}

// ---------------------------------------------------------------------------
// Evaluator: PatchTable + PatchMap + all control / local points.
// ---------------------------------------------------------------------------

struct Evaluator {
    Far::TopologyRefiner *refiner = 0;
    Far::PatchTable *table = 0;
    Far::PatchMap *map = 0;
    std::vector<Point3> points;   // refined vertices of all levels, then local points
    int numRefined = 0, numLocal = 0;
    // Per patch (absolute patch index): 1 if the patch is an exact piece of
    // the limit surface -- see classifyPatches().
    std::vector<int32_t> patchExact;
    bool infSharpPatch = false, legacyCorners = false;

    ~Evaluator() { delete map; delete table; delete refiner; }

    void build(Input const &in) {
        refiner = createRefiner(in);

        int isolation = in.hdr[8];
        if (isolation < 1 || isolation > 10) fail("isolation level must be in 1..10");

        Far::PatchTableFactory::Options opts(isolation);
        // Double precision local-point stencils: the oracle must not lose
        // accuracy in the end-cap points (float is the library default).
        opts.SetPatchPrecision<double>();
        switch (in.hdr[11]) {
            // GREGORY_BASIS gives GREGORY_TRIANGLE end caps for Loop: the
            // best (and default) choice.  LEGACY_GREGORY is Catmark-only.
            case 0: opts.SetEndCapType(Far::PatchTableFactory::Options::ENDCAP_GREGORY_BASIS); break;
            case 1: opts.SetEndCapType(Far::PatchTableFactory::Options::ENDCAP_BSPLINE_BASIS); break;
            case 2: opts.SetEndCapType(Far::PatchTableFactory::Options::ENDCAP_BILINEAR_BASIS); break;
            default: fail("bad end cap option");
        }
        opts.useInfSharpPatch = in.hdr[12] ? 1 : 0;
        // The legacy behaviour turns *smooth* corners (boundary vertices
        // with too few faces, not tagged sharp) into regular sharp-corner
        // patches, i.e. the wrong surface.  Off by default for an oracle.
        opts.generateLegacySharpCornerPatches = in.hdr[13] ? 1 : 0;
        opts.generateVaryingTables = 0;       // not needed
        opts.generateFVarTables = 0;

        // The refiner must be refined with options consistent with the patch
        // table options (inf-sharp handling), hence GetRefineAdaptiveOptions.
        refiner->RefineAdaptive(opts.GetRefineAdaptiveOptions());

        table = Far::PatchTableFactory::Create(*refiner, opts);
        if (!table) fail("PatchTableFactory failed: " + g_osdError);

        numRefined = refiner->GetNumVerticesTotal();
        numLocal = table->GetNumLocalPoints();
        interpolateAllLevels(*refiner, in.verts, points, numLocal);

        // Local (end-cap) points.  NB: PatchTable::ComputeLocalPointValues()
        // asserts single precision, so with double precision stencils we
        // apply the double stencil table ourselves.  The stencils are
        // expressed in terms of the refined vertices of all levels, and the
        // patch vertex indices of the end caps refer to numRefined + i.
        if (numLocal > 0) {
            Far::StencilTableReal<double> const *st = table->GetLocalPointStencilTable<double>();
            if (!st) fail("missing local point stencil table");
            if (st->GetNumStencils() != numLocal) fail("local point stencil count mismatch");
            std::vector<int> const &sizes = st->GetSizes();
            std::vector<Far::Index> const &offsets = st->GetOffsets();
            std::vector<Far::Index> const &idx = st->GetControlIndices();
            std::vector<double> const &w = st->GetWeights();
            for (int i = 0; i < numLocal; ++i) {
                Point3 acc{0, 0, 0};
                for (int j = 0; j < sizes[i]; ++j) {
                    Far::Index k = idx[offsets[i] + j];
                    if (k < 0 || k >= numRefined) fail("local point stencil index out of range");
                    acc.AddWithWeight(points[k], w[offsets[i] + j]);
                }
                points[numRefined + i] = acc;
            }
        }

        map = new Far::PatchMap(*table);
        if (!g_osdError.empty()) fail("OpenSubdiv reported: " + g_osdError);
        infSharpPatch = opts.useInfSharpPatch;
        legacyCorners = opts.generateLegacySharpCornerPatches;
        classifyPatches();
    }

    // Decide which patches are exact.  A LOOP patch with PatchParam::IsRegular()
    // is the exact quartic box spline of its 12 points *provided* that no
    // unresolved sharpness is left in its neighbourhood.  OpenSubdiv 3.5 stops
    // refining at the isolation level and then emits the faces still next to
    // a semi-sharp edge/vertex (sharpness > remaining levels), or to an
    // interior infinitely sharp edge when useInfSharpPatch is off, as
    // *regular* LOOP patches that simply ignore the remaining sharpness (we
    // measured errors ~2^-level against exact limit points).  So: flag a
    // regular LOOP patch as exact only if no edge/vertex touching any of its
    // control points (at the patch's refinement level) is semi-sharp, or
    // infinitely sharp & interior without useInfSharpPatch.  This is
    // conservative (it also rejects patches whose 1-ring merely touches such
    // an edge), and it only ever bites at the isolation level itself.
    // End caps (GREGORY_TRIANGLE, TRIANGLES, and the irregular LOOP patches
    // produced by ENDCAP_BSPLINE_BASIS) are approximations: never exact.
    void classifyPatches() {
        int nLevels = refiner->GetNumLevels();
        std::vector<int> levelOffset(nLevels + 1, 0);
        for (int l = 0; l < nLevels; ++l)
            levelOffset[l + 1] = levelOffset[l] + refiner->GetLevel(l).GetNumVertices();
        patchExact.assign(table->GetNumPatchesTotal(), 0);

        // Smooth one-face corners of the base mesh and their vertex children
        // on every level.  (Tested on the base level, whose topology is
        // complete; on sparse adaptive levels fringe vertices can look like
        // one-face corners.)  Refinement never creates new one-face vertices.
        std::vector<std::set<int>> smoothCorner(nLevels);
        {
            Far::TopologyLevel const &L0 = refiner->GetLevel(0);
            for (int v = 0; v < L0.GetNumVertices(); ++v)
                if (L0.GetVertexFaces(v).size() == 1 && !L0.IsVertexInfSharp(v))
                    smoothCorner[0].insert(v);
            for (int l = 0; l + 1 < nLevels; ++l)
                for (int v : smoothCorner[l]) {
                    Far::Index c = refiner->GetLevel(l).GetVertexChildVertex(v);
                    if (Far::IndexIsValid(c)) smoothCorner[l + 1].insert(c);
                }
        }
        int absIndex = 0;
        for (int a = 0; a < table->GetNumPatchArrays(); ++a) {
            PD::Type type = table->GetPatchArrayDescriptor(a).GetType();
            for (int i = 0; i < table->GetNumPatches(a); ++i, ++absIndex) {
                Far::PatchParam pp = table->GetPatchParam(a, i);
                if (type != PD::LOOP || !pp.IsRegular()) continue;
                int level = pp.GetDepth();   // == refinement level for triangles
                if (level >= nLevels) fail("patch depth beyond refiner levels");
                Far::TopologyLevel const &L = refiner->GetLevel(level);
                bool ok = true;
                Far::ConstIndexArray cvs = table->GetPatchVertices(a, i);
                for (int k = 0; k < cvs.size() && ok; ++k) {
                    int v = cvs[k] - levelOffset[level];
                    if (v < 0 || v >= L.GetNumVertices()) continue;  // not a level vertex
                    if (L.IsVertexSemiSharp(v)) ok = false;
                    if (L.IsVertexInfSharp(v) && !L.IsVertexBoundary(v) && !infSharpPatch) ok = false;
                    // generateLegacySharpCornerPatches turns smooth (untagged)
                    // one-face corners into sharp-corner regular patches: the
                    // wrong surface for VTX_BOUNDARY_EDGE_ONLY.
                    if (legacyCorners && smoothCorner[level].count(v)) ok = false;
                    Far::ConstIndexArray ve = L.GetVertexEdges(v);
                    for (int j = 0; j < ve.size() && ok; ++j) {
                        Far::Index e = ve[j];
                        if (L.IsEdgeSemiSharp(e)) ok = false;
                        if (L.IsEdgeInfSharp(e) && !L.IsEdgeBoundary(e) && !infSharpPatch) ok = false;
                    }
                }
                patchExact[absIndex] = ok ? 1 : 0;
            }
        }
    }

    // Evaluate one point.  nd = number of derivative orders (0..2).
    // out: pos[3], du[3], dv[3], duu[3], duv[3], dvv[3] (only as many as nd asks).
    // Returns the patch handle (0 if no patch was found).
    inline Far::PatchTable::PatchHandle const *
    evalPoint(int face, double u, double v, int nd, double *pos, double *du, double *dv,
              double *duu, double *duv, double *dvv) const {
        // u,v are the base triangle's parameters (c0 at (0,0), c1 at (1,0),
        // c2 at (0,1)); for Loop one ptex face == one base triangle.
        Far::PatchTable::PatchHandle const *h = map->FindPatch(face, u, v);
        if (!h) return 0;
        // NB: EvaluateBasis takes (u,v) "in base face normalized space", NOT
        // the patch-local coordinates: it calls PatchParam::NormalizeTriangle
        // itself (mapping into the sub-patch, un-rotating middle
        // sub-triangles) and scales the derivative weights by 2^depth (and
        // the sign of rotated sub-triangles), so the weights are derivatives
        // w.r.t. the base face parameters.  Normalizing here as well would
        // evaluate at the wrong place on every patch of depth > 0.

        double wP[20], wDu[20], wDv[20], wDuu[20], wDuv[20], wDvv[20];
        if (nd >= 2)      table->EvaluateBasis(*h, u, v, wP, wDu, wDv, wDuu, wDuv, wDvv);
        else if (nd == 1) table->EvaluateBasis(*h, u, v, wP, wDu, wDv);
        else              table->EvaluateBasis(*h, u, v, wP);

        Far::ConstIndexArray cvs = table->GetPatchVertices(*h);
        const int n = cvs.size();
        double p[3] = {0, 0, 0}, a[3] = {0, 0, 0}, b[3] = {0, 0, 0};
        double aa[3] = {0, 0, 0}, ab[3] = {0, 0, 0}, bb[3] = {0, 0, 0};
        for (int i = 0; i < n; ++i) {
            Point3 const &c = points[cvs[i]];
            p[0] += wP[i] * c.x; p[1] += wP[i] * c.y; p[2] += wP[i] * c.z;
            if (nd >= 1) {
                a[0] += wDu[i] * c.x; a[1] += wDu[i] * c.y; a[2] += wDu[i] * c.z;
                b[0] += wDv[i] * c.x; b[1] += wDv[i] * c.y; b[2] += wDv[i] * c.z;
            }
            if (nd >= 2) {
                aa[0] += wDuu[i] * c.x; aa[1] += wDuu[i] * c.y; aa[2] += wDuu[i] * c.z;
                ab[0] += wDuv[i] * c.x; ab[1] += wDuv[i] * c.y; ab[2] += wDuv[i] * c.z;
                bb[0] += wDvv[i] * c.x; bb[1] += wDvv[i] * c.y; bb[2] += wDvv[i] * c.z;
            }
        }
        for (int k = 0; k < 3; ++k) {
            pos[k] = p[k];
            if (nd >= 1) { du[k] = a[k]; dv[k] = b[k]; }
            if (nd >= 2) { duu[k] = aa[k]; duv[k] = ab[k]; dvv[k] = bb[k]; }
        }
        return h;
    }
};

// ---------------------------------------------------------------------------
// Modes 2 and 3: exact limit positions (mode 3: positions) of uniformly refined vertices, with the
// (face, u, v) each one sits at.  This is an *independent* check of the patch
// evaluation: it only uses subdivision + the closed-form Loop limit masks
// (PrimvarRefiner::Limit), no patches at all.
// ---------------------------------------------------------------------------

static void uniformLimitCheck(Input const &in, std::vector<int32_t> &faceOut,
                              std::vector<double> &uvOut, std::vector<double> &posOut,
                              bool limitPositions) {
    int level = in.hdr[14];
    if (level < 1 || level > 8) fail("uniform level must be in 1..8");
    Far::TopologyRefiner *refiner = createRefiner(in);
    // Limit() needs the full topology (edges, vertex rings) of the last level.
    Far::TopologyRefiner::UniformOptions uopts(level);
    uopts.fullTopologyInLastLevel = true;
    refiner->RefineUniform(uopts);

    std::vector<Point3> all;
    interpolateAllLevels(*refiner, in.verts, all, 0);
    int offsetLast = refiner->GetNumVerticesTotal() - refiner->GetLevel(level).GetNumVertices();
    std::vector<Point3> limit(refiner->GetLevel(level).GetNumVertices());
    Far::PrimvarRefinerReal<double> primvar(*refiner);
    Point3 const *srcLast = all.data() + offsetLast;
    Point3 *dstLimit = limit.data();
    if (limitPositions) {
        primvar.Limit(srcLast, dstLimit);
        if (!g_osdError.empty()) fail("PrimvarRefiner::Limit failed: " + g_osdError);
    } else {
        // Mode 3: report the level-'level' vertices themselves (plain uniform refinement).
        std::copy(srcLast, srcLast + limit.size(), dstLimit);
    }

    // For each base face track, level by level, the (u,v) of every vertex of
    // its descendant faces in the base face's chart.  Vertex children keep
    // their parent's (u,v); edge children sit at the midpoint of the edge.
    // (This needs no assumption about child ordering.)
    for (int f = 0; f < in.F(); ++f) {
        std::map<int, std::pair<double, double>> uvOf;
        Far::ConstIndexArray fv = refiner->GetLevel(0).GetFaceVertices(f);
        uvOf[fv[0]] = {0.0, 0.0};
        uvOf[fv[1]] = {1.0, 0.0};
        uvOf[fv[2]] = {0.0, 1.0};
        std::vector<int> facesAtLevel(1, f);
        for (int l = 0; l < level; ++l) {
            Far::TopologyLevel const &L = refiner->GetLevel(l);
            std::map<int, std::pair<double, double>> next;
            std::vector<int> childFaces;
            for (int pf : facesAtLevel) {
                Far::ConstIndexArray verts = L.GetFaceVertices(pf);
                Far::ConstIndexArray edges = L.GetFaceEdges(pf);
                for (int i = 0; i < verts.size(); ++i)
                    next[L.GetVertexChildVertex(verts[i])] = uvOf.at(verts[i]);
                for (int i = 0; i < edges.size(); ++i) {
                    Far::ConstIndexArray ev = L.GetEdgeVertices(edges[i]);
                    auto a = uvOf.at(ev[0]), b = uvOf.at(ev[1]);
                    next[L.GetEdgeChildVertex(edges[i])] = {0.5 * (a.first + b.first),
                                                            0.5 * (a.second + b.second)};
                }
                Far::ConstIndexArray cf = L.GetFaceChildFaces(pf);
                for (int i = 0; i < cf.size(); ++i) childFaces.push_back(cf[i]);
            }
            uvOf.swap(next);
            facesAtLevel.swap(childFaces);
        }
        for (auto const &kv : uvOf) {
            faceOut.push_back(f);
            uvOut.push_back(kv.second.first);
            uvOut.push_back(kv.second.second);
            Point3 const &p = limit[kv.first];
            posOut.push_back(p.x); posOut.push_back(p.y); posOut.push_back(p.z);
        }
    }
    delete refiner;
}

// ---------------------------------------------------------------------------

static void run(const char *inPath, const char *outPath) {
    Far::SetErrorCallback(osdErrorCallback);
    Input in;
    readInput(inPath, in);
    const int P = in.P();
    const int mode = in.mode();
    int nd = in.hdr[9];
    if (nd < 0 || nd > 2) fail("derivatives must be 0, 1 or 2");

    int32_t ohdr[16] = {0};
    double ostats[8] = {0};
    std::vector<double> timings;
    std::vector<int32_t> arrays;

    std::vector<double> pos, du, dv, duu, duv, dvv;
    std::vector<int32_t> ptype, pdepth, prot, preg, pbnd, pidx, pexact;
    std::vector<int32_t> chkFace;
    std::vector<double> chkUV, chkPos;
    int notFound = 0;

    if (mode == 2 || mode == 3) {
        uniformLimitCheck(in, chkFace, chkUV, chkPos, mode == 2);
    } else if (mode == 0 || mode == 1) {
        double t0 = now();
        Evaluator ev;
        ev.build(in);
        ostats[0] = now() - t0;

        for (int a = 0; a < ev.table->GetNumPatchArrays(); ++a) {
            arrays.push_back((int32_t)ev.table->GetPatchArrayDescriptor(a).GetType());
            arrays.push_back(ev.table->GetNumPatches(a));
        }
        ohdr[4] = ev.table->GetNumPatchesTotal();
        ohdr[5] = ev.numLocal;
        ohdr[6] = ev.numRefined;
        ohdr[7] = ev.refiner->GetMaxLevel();

        if (mode == 1) {
            // Timing: positions + first derivatives, single thread, writing
            // into preallocated output arrays.  Only the evaluation loop
            // (patch lookup + basis + combination of points) is timed.
            nd = 1;
            pos.assign((size_t)P * 3, 0.0); du.assign((size_t)P * 3, 0.0); dv.assign((size_t)P * 3, 0.0);
            int reps = std::max(1, (int)in.hdr[10]);
            double checksum = 0.0;
            for (int r = 0; r < reps; ++r) {
                double ts = now();
                for (int p = 0; p < P; ++p) {
                    ev.evalPoint(in.faceIds[p], in.uv[2 * p], in.uv[2 * p + 1], 1,
                                 &pos[3 * p], &du[3 * p], &dv[3 * p], 0, 0, 0);
                }
                timings.push_back(now() - ts);
                if (P > 0) checksum += pos[0] + du[3 * (P - 1)];   // keep the loop observable
            }
            std::vector<double> s = timings;
            std::sort(s.begin(), s.end());
            size_t m = s.size();
            ostats[1] = (m % 2) ? s[m / 2] : 0.5 * (s[m / 2 - 1] + s[m / 2]);
            ostats[2] = s[0];
            ostats[3] = checksum;
        } else {
            pos.assign((size_t)P * 3, std::numeric_limits<double>::quiet_NaN());
            if (nd >= 1) { du = pos; dv = pos; }
            if (nd >= 2) { duu = pos; duv = pos; dvv = pos; }
            ptype.assign(P, 0); pdepth.assign(P, -1); prot.assign(P, 0);
            preg.assign(P, 0); pbnd.assign(P, 0); pidx.assign(P, -1); pexact.assign(P, 0);
            double dummy[3];
            for (int p = 0; p < P; ++p) {
                Far::PatchTable::PatchHandle const *h = ev.evalPoint(
                    in.faceIds[p], in.uv[2 * p], in.uv[2 * p + 1], nd, &pos[3 * p],
                    nd >= 1 ? &du[3 * p] : dummy, nd >= 1 ? &dv[3 * p] : dummy,
                    nd >= 2 ? &duu[3 * p] : dummy, nd >= 2 ? &duv[3 * p] : dummy,
                    nd >= 2 ? &dvv[3 * p] : dummy);
                if (!h) { ++notFound; continue; }
                Far::PatchParam pp = ev.table->GetPatchParam(*h);
                ptype[p] = (int32_t)ev.table->GetPatchDescriptor(*h).GetType();
                pdepth[p] = pp.GetDepth();
                prot[p] = pp.IsTriangleRotated() ? 1 : 0;
                preg[p] = pp.IsRegular() ? 1 : 0;
                pbnd[p] = pp.GetBoundary();
                pidx[p] = h->patchIndex;
                pexact[p] = ev.patchExact[h->patchIndex];
            }
        }
    } else {
        fail("bad mode");
    }

    ohdr[0] = 1;
    ohdr[1] = 0;
    ohdr[2] = P;
    ohdr[3] = nd;
    ohdr[8] = (int32_t)(arrays.size() / 2);
    ohdr[9] = (int32_t)timings.size();
    ohdr[10] = (int32_t)chkFace.size();
    ohdr[11] = notFound;

    Writer w(outPath);
    w.write("LDOSDOU1", 8);
    w.write(ohdr, 16);
    w.write(ostats, 8);
    w.write(arrays.data(), arrays.size());
    w.write(timings.data(), timings.size());
    if (mode == 0) {
        w.write(pos.data(), pos.size());
        if (nd >= 1) { w.write(du.data(), du.size()); w.write(dv.data(), dv.size()); }
        if (nd >= 2) {
            w.write(duu.data(), duu.size()); w.write(duv.data(), duv.size());
            w.write(dvv.data(), dvv.size());
        }
        w.write(ptype.data(), P); w.write(pdepth.data(), P); w.write(prot.data(), P);
        w.write(preg.data(), P);  w.write(pbnd.data(), P);   w.write(pidx.data(), P);
        w.write(pexact.data(), P);
    } else if (mode == 2 || mode == 3) {
        w.write(chkFace.data(), chkFace.size());
        w.write(chkUV.data(), chkUV.size());
        w.write(chkPos.data(), chkPos.size());
    }
}

int main(int argc, char **argv) {
    if (argc != 3) {
        std::fprintf(stderr, "usage: %s INPUT OUTPUT\n", argv[0]);
        return 2;
    }
    try {
        run(argv[1], argv[2]);
    } catch (std::exception const &e) {
        std::fprintf(stderr, "osd_loop error: %s\n", e.what());
        return 1;
    }
    return 0;
}
