/*
 * solvers.c -- embedded ODE solvers for fmi2DoStep (fmi2_co_simulation.c).
 *
 * Both methods share the error norm and the step-size control:
 *
 *   error norm   err = max_i |e_i| / sk_i over the first N = n_error
 *                states, sk_i = atol_i + rtol max(|x_i|, |x1_i|),
 *                atol_i = rtol * atol_scale * nominal_i;  a step is accepted
 *                if err <= 1.
 *   step control PI controller (Gustafsson; the variant of Hairer's DOPRI5):
 *                h_new = h / clamp(err^a / err_prev^beta / 0.9), a = 1/k -
 *                0.75 beta, beta = 0.04, k the order of the error estimate
 *                plus one; after a rejection the step only shrinks.  Steps are
 *                clipped to a limit (the end of the communication step, or
 *                with dense output the stop time), and that clipping does
 *                not reduce the step size carried to the next step.  A
 *                non-finite derivative or state in a trial step rejects it
 *                (h / 4).
 *   dense output the last step of a call is kept as an interpolant (OdeDense),
 *                so a caller can step past communication points and
 *                interpolate there instead of cutting steps at each.
 *
 * Dormand-Prince 5(4) (Hairer, Norsett, Wanner I, II.5): 7 stages, FSAL,
 * so 6 right-hand sides per step.
 *
 * DOP853 (Hairer, Norsett, Wanner I, II.10, and the coefficients of Hairer's
 * dop853.f): order 8, 12 stages, f at the new point only once a step is
 * accepted (FSAL): 12 right-hand sides per accepted step, 11 per rejected
 * one.  Its error estimate combines the embedded estimators of orders 5 and
 * 3 as dop853.f does, h err5^2 / sqrt(err5^2 + 0.01 err3^2), of their max
 * norms (so every sensitivity is held to the tolerance, as with
 * Dormand-Prince 5(4)).  Its dense output has order 7 (contd8) and
 * costs 3 more right-hand sides, taken only for a step that covers a
 * communication point.  At tight tolerances it takes far fewer right-hand
 * sides than Dormand-Prince 5(4) for the same error.
 *
 * ROS34PW2 (Rang & Angermann, BIT 45 (2005) 761-787): a Rosenbrock-W method
 * of order 3 with an embedded method of order 2, 4 stages, stiffly accurate
 * and L-stable.  Chosen because it is a W-method: its order conditions hold
 * for ANY matrix W in the stage equations, not only the exact Jacobian.
 * That lets us
 *   - use the sensitivity system's block lower-triangular Jacobian
 *         W = [J 0 ... ; B_1 J 0 ... ; B_2 0 J ...],  B_j = d(J s_j + f_p_j)/dx
 *     (J = state_jacobian, the model states' exact Jacobian) with B_j v
 *     from the model's exact directional derivative: one per stage, and
 *     one LU of the n_model_states x n_model_states matrix I - gamma h J
 *     per step serves every block (the system is solved by block forward
 *     substitution).  Without the B_j (sensitivity_coupling = 0: W =
 *     diag(J, ..., J)) the order is the same but the sensitivities' error
 *     constants are not: at the same steps their global error is 2-6x
 *     larger (measured on a pendulum chain and the double slider); and
 *     with the df/dt term below, the uncoupled sensitivities of the loader
 *     come out 30-330x less accurate than its states;
 *   - take df/dt of non-autonomous systems (sys->time_dependent) as a
 *     forward difference in t, once per accepted point (Hairer's RODAS
 *     does the same).  Dropping it (a zero time column of W) would cost no
 *     order either, but measured on the loader it made the local error of
 *     the cost integral 3x its error estimate (both ~h^5), so that the
 *     cost came out 1600x cs_rtol off at cs_rtol 1e-6; with the term its
 *     local error at the same step is 1e6 times smaller;
 *   - keep J for all attempts at the same point.
 * A classical Rosenbrock method (RODAS, ROS3P) would lose order with the
 * block-diagonal W or an approximate df/dt.  L-stability and stiff accuracy
 * damp the stiff controller modes at large steps.  We use the form without
 * matrix-vector products (Hairer & Wanner II, IV.7, eq. (7.25)):
 *   (I - gamma h W) u_i = gamma h (f(t + alpha_i h, x + sum_j a_ij u_j)
 *                                  + sum_j c_ij / h u_j + gamma_i h df/dt),
 * gamma_i the row sums of Gamma,
 *   x1 = x + sum_i m_i u_i,  error = sum_i (m_i - mhat_i) u_i,
 * with a = alpha Gamma^-1, c = diag(1/gamma) - Gamma^-1, m = b Gamma^-1,
 * mhat = bhat Gamma^-1, computed from the published alpha, Gamma, b, bhat.
 * 4 right-hand sides per step (the first is f at the step's start) and
 * with the sensitivity coupling 4 directional derivatives; one Jacobian
 * (and for a time-dependent model one more right-hand side, for df/dt) per
 * accepted point; one LU per attempt.
 */
#include <float.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "model_interface.h"
#include "solvers.h"

/* The passes over all states (the stages, error norms, interpolants and the
 * Adams method's differences; WIDE_CLONES below) are compiled twice, for
 * x86-64's baseline SSE2 and for AVX2, and the loader picks the one the
 * processor runs (GCC's function multiversioning, a local ifunc of glibc):
 * they run twice as wide, 7-13 % of an Adams run on the double slider and
 * the chain N = 8.  "avx2" enables neither FMA nor any reassociation, so
 * every operation and its rounding are the baseline's: the results are the
 * same bit for bit on every processor.  Elsewhere (other compilers, C
 * libraries without ifunc, other processors), or with -DCODESIGN_NO_CLONES,
 * the baseline build alone.  Only static functions are cloned: GCC gives a
 * cloned global function a default-visibility symbol, which the FMU would
 * export. */
#if defined(__GNUC__) && !defined(__clang__) && !defined(__INTEL_COMPILER) && \
    defined(__x86_64__) && defined(__linux__) && defined(__GLIBC__) &&         \
    !defined(CODESIGN_NO_CLONES)
#define WIDE_CLONES __attribute__((target_clones("avx2", "default")))
#else
#define WIDE_CLONES
#endif

/* ---- Dormand-Prince 5(4) ------------------------------------------------ */

static const double DP_C2 = 1.0 / 5.0, DP_C3 = 3.0 / 10.0, DP_C4 = 4.0 / 5.0,
                    DP_C5 = 8.0 / 9.0;
static const double DP_A21 = 1.0 / 5.0;
static const double DP_A31 = 3.0 / 40.0, DP_A32 = 9.0 / 40.0;
static const double DP_A41 = 44.0 / 45.0, DP_A42 = -56.0 / 15.0,
                    DP_A43 = 32.0 / 9.0;
static const double DP_A51 = 19372.0 / 6561.0, DP_A52 = -25360.0 / 2187.0,
                    DP_A53 = 64448.0 / 6561.0, DP_A54 = -212.0 / 729.0;
static const double DP_A61 = 9017.0 / 3168.0, DP_A62 = -355.0 / 33.0,
                    DP_A63 = 46732.0 / 5247.0, DP_A64 = 49.0 / 176.0,
                    DP_A65 = -5103.0 / 18656.0;
static const double DP_A71 = 35.0 / 384.0, DP_A73 = 500.0 / 1113.0,
                    DP_A74 = 125.0 / 192.0, DP_A75 = -2187.0 / 6784.0,
                    DP_A76 = 11.0 / 84.0;
/* dense output (Hairer's dopri5, contd5): the 4th-order continuous extension */
static const double DP_D1 = -12715105075.0 / 11282082432.0,
                    DP_D3 = 87487479700.0 / 32700410799.0,
                    DP_D4 = -10690763975.0 / 1880347072.0,
                    DP_D5 = 701980252875.0 / 199316789632.0,
                    DP_D6 = -1453857185.0 / 822651844.0,
                    DP_D7 = 69997945.0 / 29380423.0;
static const double DP_E1 = 71.0 / 57600.0, DP_E3 = -71.0 / 16695.0,
                    DP_E4 = 71.0 / 1920.0, DP_E5 = -17253.0 / 339200.0,
                    DP_E6 = 22.0 / 525.0, DP_E7 = -1.0 / 40.0;

/* ---- DOP853 -------------------------------------------------------------- */
/* nodes c_i, i = 1..16 (stages 14..16: the dense output's) */
static const double D8_C[16] = {
    0.0, 0.526001519587677318785587544488e-01,
    0.789002279381515978178381316732e-01, 0.118350341907227396726757197510,
    0.281649658092772603273242802490, 0.333333333333333333333333333333,
    0.25, 0.307692307692307692307692307692,
    0.651282051282051282051282051282, 0.6,
    0.857142857142857142857142857142, 1.0,
    1.0, 0.1,
    0.2, 0.777777777777777777777777777778,
};
/* A[i][j], stage i + 1 from stage j + 1 (only the nonzeros are used below) */
static const double D8_A2_1 = 5.26001519587677318785587544488e-2;
static const double D8_A3_1 = 1.97250569845378994544595329183e-2;
static const double D8_A3_2 = 5.91751709536136983633785987549e-2;
static const double D8_A4_1 = 2.95875854768068491816892993775e-2;
static const double D8_A4_3 = 8.87627564304205475450678981324e-2;
static const double D8_A5_1 = 2.41365134159266685502369798665e-1;
static const double D8_A5_3 = -8.84549479328286085344864962717e-1;
static const double D8_A5_4 = 9.24834003261792003115737966543e-1;
static const double D8_A6_1 = 3.7037037037037037037037037037e-2;
static const double D8_A6_4 = 1.70828608729473871279604482173e-1;
static const double D8_A6_5 = 1.25467687566822425016691814123e-1;
static const double D8_A7_1 = 3.7109375e-2;
static const double D8_A7_4 = 1.70252211019544039314978060272e-1;
static const double D8_A7_5 = 6.02165389804559606850219397283e-2;
static const double D8_A7_6 = -1.7578125e-2;
static const double D8_A8_1 = 3.70920001185047927108779319836e-2;
static const double D8_A8_4 = 1.70383925712239993810214054705e-1;
static const double D8_A8_5 = 1.07262030446373284651809199168e-1;
static const double D8_A8_6 = -1.53194377486244017527936158236e-2;
static const double D8_A8_7 = 8.27378916381402288758473766002e-3;
static const double D8_A9_1 = 6.24110958716075717114429577812e-1;
static const double D8_A9_4 = -3.36089262944694129406857109825;
static const double D8_A9_5 = -8.68219346841726006818189891453e-1;
static const double D8_A9_6 = 2.75920996994467083049415600797e1;
static const double D8_A9_7 = 2.01540675504778934086186788979e1;
static const double D8_A9_8 = -4.34898841810699588477366255144e1;
static const double D8_A10_1 = 4.77662536438264365890433908527e-1;
static const double D8_A10_4 = -2.48811461997166764192642586468;
static const double D8_A10_5 = -5.90290826836842996371446475743e-1;
static const double D8_A10_6 = 2.12300514481811942347288949897e1;
static const double D8_A10_7 = 1.52792336328824235832596922938e1;
static const double D8_A10_8 = -3.32882109689848629194453265587e1;
static const double D8_A10_9 = -2.03312017085086261358222928593e-2;
static const double D8_A11_1 = -9.3714243008598732571704021658e-1;
static const double D8_A11_4 = 5.18637242884406370830023853209;
static const double D8_A11_5 = 1.09143734899672957818500254654;
static const double D8_A11_6 = -8.14978701074692612513997267357;
static const double D8_A11_7 = -1.85200656599969598641566180701e1;
static const double D8_A11_8 = 2.27394870993505042818970056734e1;
static const double D8_A11_9 = 2.49360555267965238987089396762;
static const double D8_A11_10 = -3.0467644718982195003823669022;
static const double D8_A12_1 = 2.27331014751653820792359768449;
static const double D8_A12_4 = -1.05344954667372501984066689879e1;
static const double D8_A12_5 = -2.00087205822486249909675718444;
static const double D8_A12_6 = -1.79589318631187989172765950534e1;
static const double D8_A12_7 = 2.79488845294199600508499808837e1;
static const double D8_A12_8 = -2.85899827713502369474065508674;
static const double D8_A12_9 = -8.87285693353062954433549289258;
static const double D8_A12_10 = 1.23605671757943030647266201528e1;
static const double D8_A12_11 = 6.43392746015763530355970484046e-1;
static const double D8_A13_1 = 5.42937341165687622380535766363e-2;
static const double D8_A13_6 = 4.45031289275240888144113950566;
static const double D8_A13_7 = 1.89151789931450038304281599044;
static const double D8_A13_8 = -5.8012039600105847814672114227;
static const double D8_A13_9 = 3.1116436695781989440891606237e-1;
static const double D8_A13_10 = -1.52160949662516078556178806805e-1;
static const double D8_A13_11 = 2.01365400804030348374776537501e-1;
static const double D8_A13_12 = 4.47106157277725905176885569043e-2;
static const double D8_A14_1 = 5.61675022830479523392909219681e-2;
static const double D8_A14_7 = 2.53500210216624811088794765333e-1;
static const double D8_A14_8 = -2.46239037470802489917441475441e-1;
static const double D8_A14_9 = -1.24191423263816360469010140626e-1;
static const double D8_A14_10 = 1.5329179827876569731206322685e-1;
static const double D8_A14_11 = 8.20105229563468988491666602057e-3;
static const double D8_A14_12 = 7.56789766054569976138603589584e-3;
static const double D8_A14_13 = -8.298e-3;
static const double D8_A15_1 = 3.18346481635021405060768473261e-2;
static const double D8_A15_6 = 2.83009096723667755288322961402e-2;
static const double D8_A15_7 = 5.35419883074385676223797384372e-2;
static const double D8_A15_8 = -5.49237485713909884646569340306e-2;
static const double D8_A15_11 = -1.08347328697249322858509316994e-4;
static const double D8_A15_12 = 3.82571090835658412954920192323e-4;
static const double D8_A15_13 = -3.40465008687404560802977114492e-4;
static const double D8_A15_14 = 1.41312443674632500278074618366e-1;
static const double D8_A16_1 = -4.28896301583791923408573538692e-1;
static const double D8_A16_6 = -4.69762141536116384314449447206;
static const double D8_A16_7 = 7.68342119606259904184240953878;
static const double D8_A16_8 = 4.06898981839711007970213554331;
static const double D8_A16_9 = 3.56727187455281109270669543021e-1;
static const double D8_A16_13 = -1.39902416515901462129418009734e-3;
static const double D8_A16_14 = 2.9475147891527723389556272149;
static const double D8_A16_15 = -9.15095847217987001081870187138;
/* 5th-order error estimator E5 and 3rd-order E3 = b - bhat3 (bhat3 at stages 1, 9, 12) */
static const double D8_E5_1 = 0.1312004499419488073250102996e-1;
static const double D8_E5_6 = -0.1225156446376204440720569753e+1;
static const double D8_E5_7 = -0.4957589496572501915214079952;
static const double D8_E5_8 = 0.1664377182454986536961530415e+1;
static const double D8_E5_9 = -0.3503288487499736816886487290;
static const double D8_E5_10 = 0.3341791187130174790297318841;
static const double D8_E5_11 = 0.8192320648511571246570742613e-1;
static const double D8_E5_12 = -0.2235530786388629525884427845e-1;
static const double D8_BHH_1 = 0.244094488188976377952755905512;
static const double D8_BHH_9 = 0.733846688281611857341361741547;
static const double D8_BHH_12 = 0.220588235294117647058823529412e-1;
/* dense output (contd8): rows 5..8 of the interpolant, over the 16 stages */
static const double D8_D5_1 = -0.84289382761090128651353491142e+1;
static const double D8_D5_6 = 0.56671495351937776962531783590;
static const double D8_D5_7 = -0.30689499459498916912797304727e+1;
static const double D8_D5_8 = 0.23846676565120698287728149680e+1;
static const double D8_D5_9 = 0.21170345824450282767155149946e+1;
static const double D8_D5_10 = -0.87139158377797299206789907490;
static const double D8_D5_11 = 0.22404374302607882758541771650e+1;
static const double D8_D5_12 = 0.63157877876946881815570249290;
static const double D8_D5_13 = -0.88990336451333310820698117400e-1;
static const double D8_D5_14 = 0.18148505520854727256656404962e+2;
static const double D8_D5_15 = -0.91946323924783554000451984436e+1;
static const double D8_D5_16 = -0.44360363875948939664310572000e+1;
static const double D8_D6_1 = 0.10427508642579134603413151009e+2;
static const double D8_D6_6 = 0.24228349177525818288430175319e+3;
static const double D8_D6_7 = 0.16520045171727028198505394887e+3;
static const double D8_D6_8 = -0.37454675472269020279518312152e+3;
static const double D8_D6_9 = -0.22113666853125306036270938578e+2;
static const double D8_D6_10 = 0.77334326684722638389603898808e+1;
static const double D8_D6_11 = -0.30674084731089398182061213626e+2;
static const double D8_D6_12 = -0.93321305264302278729567221706e+1;
static const double D8_D6_13 = 0.15697238121770843886131091075e+2;
static const double D8_D6_14 = -0.31139403219565177677282850411e+2;
static const double D8_D6_15 = -0.93529243588444783865713862664e+1;
static const double D8_D6_16 = 0.35816841486394083752465898540e+2;
static const double D8_D7_1 = 0.19985053242002433820987653617e+2;
static const double D8_D7_6 = -0.38703730874935176555105901742e+3;
static const double D8_D7_7 = -0.18917813819516756882830838328e+3;
static const double D8_D7_8 = 0.52780815920542364900561016686e+3;
static const double D8_D7_9 = -0.11573902539959630126141871134e+2;
static const double D8_D7_10 = 0.68812326946963000169666922661e+1;
static const double D8_D7_11 = -0.10006050966910838403183860980e+1;
static const double D8_D7_12 = 0.77771377980534432092869265740;
static const double D8_D7_13 = -0.27782057523535084065932004339e+1;
static const double D8_D7_14 = -0.60196695231264120758267380846e+2;
static const double D8_D7_15 = 0.84320405506677161018159903784e+2;
static const double D8_D7_16 = 0.11992291136182789328035130030e+2;
static const double D8_D8_1 = -0.25693933462703749003312586129e+2;
static const double D8_D8_6 = -0.15418974869023643374053993627e+3;
static const double D8_D8_7 = -0.23152937917604549567536039109e+3;
static const double D8_D8_8 = 0.35763911791061412378285349910e+3;
static const double D8_D8_9 = 0.93405324183624310003907691704e+2;
static const double D8_D8_10 = -0.37458323136451633156875139351e+2;
static const double D8_D8_11 = 0.10409964950896230045147246184e+3;
static const double D8_D8_12 = 0.29840293426660503123344363579e+2;
static const double D8_D8_13 = -0.43533456590011143754432175058e+2;
static const double D8_D8_14 = 0.96324553959188282948394950600e+2;
static const double D8_D8_15 = -0.39177261675615439165231486172e+2;
static const double D8_D8_16 = -0.14972683625798562581422125276e+3;

/* ---- ROS34PW2 in transformed form -----------------------------------------
 * Published (Rang & Angermann 2005, Table 4): gamma = 0.435866521508459,
 * alpha21 = 0.87173304301691801, alpha31 = 0.84457060015369423,
 * alpha32 = -0.11299064236484185, alpha43 = 1;
 * gamma21 = -0.87173304301691801, gamma31 = -0.90338057013044082,
 * gamma32 = 0.054180672388095326, gamma41 = 0.24212380706095346,
 * gamma42 = -1.2232505839045147, gamma43 = 0.54526025533510214;
 * b = (0.24212380706095346, -1.2232505839045147, 1.5452602553351020,
 *      0.435866521508459),
 * bhat = (0.37810903145819369, -0.096042292212423178, 0.5,
 *         0.2179332607542295).  Transformed as in the header comment. */
static const double RW_GAMMA = 0.435866521508459;
static const double RW_ALPHA[4] = {0.0, 0.87173304301691801, 0.73157995778885237,
                                   1.0};
static const double RW_A[4][3] = {
    {0.0, 0.0, 0.0},
    {2.0, 0.0, 0.0},
    {1.4192173174557652, -0.25923221167296978, 0.0},
    {4.1847604823191613, -0.28519201735549599, 2.2942803602790423}};
static const double RW_C[4][3] = {
    {0.0, 0.0, 0.0},
    {-4.5885607205580836, 0.0, 0.0},
    {-4.1847604823191613, 0.28519201735549599, 0.0},
    {-6.3681792001283597, -6.7956209444668367, 2.8700986043310550}};
static const double RW_M[4] = {4.1847604823191613, -0.28519201735549599,
                               2.2942803602790423, 1.0};
static const double RW_MHAT[4] = {3.9070105346711927, 1.1180478778205032,
                                  0.5216502326114911, 0.5};
/* gamma_i = sum_j gamma_ij (gamma_ii = gamma): the weights of h df/dt; the
 * last is 0 (to the published digits) */
static const double RW_GAMMA_SUM[4] = {0.435866521508459, -0.435866521508459,
                                       -0.41333337623388649, 0.0};

/* ---- common ------------------------------------------------------------- */

typedef struct Integrator {
    const OdeSystem *sys;
    const OdeSettings *set;
    OdeStatistics *stats;
    size_t bad_index; /* first non-finite component of the last bad trial */
    int bad;          /* the last rejection was a non-finite trial */
    double h_lambda;  /* explicit methods: the last trial's estimate of h |lambda|
                         (negative: none) */
} Integrator;

/* h |lambda| at which the explicit methods count a step as stability-limited
 * (dopri5.f's and dop853.f's values) */
#ifndef ODE_DOPRI_BOUNDARY
#define ODE_DOPRI_BOUNDARY 3.25
#endif
#ifndef ODE_DOP853_BOUNDARY
#define ODE_DOP853_BOUNDARY 6.1
#endif

/* h |lambda| from two evaluations at t + h: h |f(a) - f(b)| / |a - b| over the
 * model states (dopri5.f's stiffness test); -1 if a == b */
static double lambda_estimate(size_t nb, double h, const double *fa,
                              const double *fb, const double *a, const double *b)
{
    double num = 0.0, den = 0.0;
    size_t i;
    for (i = 0; i < nb; ++i) {
        num += (fa[i] - fb[i]) * (fa[i] - fb[i]);
        den += (a[i] - b[i]) * (a[i] - b[i]);
    }
    return den > 0.0 ? fabs(h) * sqrt(num / den) : -1.0;
}

/* 1 if any of v is inf or NaN (an exponent field of all ones carries into
 * the sign bit): integer operations without an early exit, so the loop
 * vectorizes -- it runs on every stage of every step */
static int any_nonfinite(size_t n, const double *v)
{
    const uint64_t exponent = UINT64_C(0x7ff0000000000000),
                   carry = UINT64_C(0x0010000000000000);
    uint64_t bad = 0;
    size_t i;
    for (i = 0; i < n; ++i) {
        uint64_t bits;
        memcpy(&bits, v + i, sizeof bits);
        bad |= (bits & exponent) + carry;
    }
    return (int)(bad >> 63);
}

static int first_nonfinite(size_t n, const double *v, size_t *index)
{
    size_t i;
    if (!any_nonfinite(n, v))
        return 0;
    for (i = 0; i < n; ++i) {
        if (!isfinite(v[i])) {
            *index = i;
            return 1;
        }
    }
    return 0;
}

/* ODE_OK, ODE_NOT_FINITE (remembered in it->bad_index) or ODE_MODEL_ERROR */
WIDE_CLONES
static int rhs(Integrator *it, double t, const double *x, double *dx)
{
    int status;
    it->stats->rhs_evaluations++;
    status = it->sys->rhs(it->sys->user, t, x, dx);
    if (status == ODE_OK && first_nonfinite(it->sys->n, dx, &it->bad_index))
        status = ODE_NOT_FINITE;
    else if (status == ODE_NOT_FINITE)
        first_nonfinite(it->sys->n, dx, &it->bad_index);
    return status;
}

/* f = f(t, x) unless *f_valid already says so: ODE_OK, ODE_MODEL_ERROR, or
 * ODE_FAILED after logging which derivative is not finite (at an accepted
 * point there is no smaller step to retry). */
static int derivative_at(Integrator *it, double t, const double *x, double *f,
                         int *f_valid)
{
    int s;
    if (*f_valid)
        return ODE_OK;
    s = rhs(it, t, x, f);
    if (s == ODE_NOT_FINITE)
        it->sys->log(it->sys->user, "der(%s) is not finite at t=%.17g",
                     it->sys->names[it->bad_index], t);
    if (s != ODE_OK)
        return s == ODE_NOT_FINITE ? ODE_FAILED : s;
    *f_valid = 1;
    return ODE_OK;
}

/* max(a, b) for the error norms' per-state loops: fmax is a libm call there
 * (its rule for a NaN keeps the compiler from a max instruction), two per
 * state and step.  The same value as fmax(a, b) wherever a is not NaN: the
 * norms' running maxima never are, and their states are finite. */
static double larger(double a, double b) { return b > a ? b : a; }

static double atol_of(const Integrator *it, size_t i)
{
    return it->set->rtol * it->set->atol_scale * it->sys->nominal[i];
}

/* max_i |e_i| / sk_i over the controlled states.  The max norm, not the
 * usual RMS: with many sensitivity states an RMS lets one state (the cost J,
 * one gradient entry) carry sqrt(n) times the tolerance, and the optimiser
 * needs each of them. */
static double error_norm(const Integrator *it, const double *x, const double *x1,
                         const double *e)
{
    size_t i, n = it->sys->n_error;
    double worst = 0.0;
    for (i = 0; i < n; ++i) {
        double sk = atol_of(it, i) + it->set->rtol * larger(fabs(x[i]), fabs(x1[i]));
        worst = larger(worst, fabs(e[i]) / sk);
    }
    return worst;
}

static double weighted_rms(const Integrator *it, const double *x, const double *v)
{
    size_t i, n = it->sys->n_error;
    double sum = 0.0;
    for (i = 0; i < n; ++i) {
        double r = v[i] / (atol_of(it, i) + it->set->rtol * fabs(x[i]));
        sum += r * r;
    }
    return n > 0 ? sqrt(sum / (double)n) : 0.0;
}

/* Hairer's starting step (HNW I, II.4): one explicit Euler probe. */
static int starting_step(Integrator *it, double t, double t_end, double hmax,
                         const double *x, const double *f, double order,
                         double *x1, double *f1, double *h)
{
    size_t i, n = it->sys->n;
    double d0 = weighted_rms(it, x, x), d1 = weighted_rms(it, x, f), d2, dm;
    double h0 = (d0 < 1e-5 || d1 < 1e-5) ? 1e-6 : 0.01 * d0 / d1;
    int status;
    h0 = fmin(fmin(h0, hmax), t_end - t);
    for (i = 0; i < n; ++i)
        x1[i] = x[i] + h0 * f[i];
    status = rhs(it, t + h0, x1, f1);
    if (status == ODE_MODEL_ERROR)
        return status;
    if (status == ODE_NOT_FINITE) {
        *h = h0 * 1e-3; /* the step control takes it from there */
        return ODE_OK;
    }
    for (i = 0; i < n; ++i)
        f1[i] -= f[i];
    d2 = weighted_rms(it, x, f1) / h0;
    dm = fmax(d1, d2);
    *h = dm <= 1e-15 ? fmax(1e-6, h0 * 1e-3) : pow(0.01 / dm, 1.0 / order);
    *h = fmin(fmin(100.0 * h0, *h), hmax);
    return ODE_OK;
}

typedef struct Controller {
    double expo1, beta, shrink_limit, grow_limit, safety;
} Controller;

static double accepted_step(const Controller *c, double h, double err,
                            double err_prev)
{
    double fac = pow(err, c->expo1) / pow(err_prev, c->beta) / c->safety;
    fac = fmax(1.0 / c->grow_limit, fmin(1.0 / c->shrink_limit, fac));
    return h / fac;
}

static double rejected_step(const Controller *c, double h, double err)
{
    return h / fmin(1.0 / c->shrink_limit, pow(err, c->expo1) / c->safety);
}

/* ---- one trial step of each method ---------------------------------------
 * Return ODE_OK with *err (or *finite = 0), or ODE_MODEL_ERROR / ODE_FAILED. */

/* t1: the step's end, t + h up to rounding (exactly t_end on the last step,
 * so that the FSAL derivative belongs to t_end). */
WIDE_CLONES
static int dopri_trial(Integrator *it, double t, double h, double t1, const double *x,
                       const double *k1, double *work, double *x1, double *k7,
                       double *err, int *finite)
{
    size_t i, n = it->sys->n;
    double *k2 = work, *k3 = k2 + n, *k4 = k3 + n, *k5 = k4 + n, *k6 = k5 + n,
           *y = k6 + n, *e = y + n;
    int s;
#define DP_STAGE(out, time, expr)                                              \
    for (i = 0; i < n; ++i)                                                    \
        y[i] = x[i] + h * (expr);                                              \
    s = rhs(it, time, y, out);                                                 \
    if (s != ODE_OK)                                                           \
        goto done;
    DP_STAGE(k2, t + DP_C2 * h, DP_A21 * k1[i])
    DP_STAGE(k3, t + DP_C3 * h, DP_A31 * k1[i] + DP_A32 * k2[i])
    DP_STAGE(k4, t + DP_C4 * h, DP_A41 * k1[i] + DP_A42 * k2[i] + DP_A43 * k3[i])
    DP_STAGE(k5, t + DP_C5 * h,
             DP_A51 * k1[i] + DP_A52 * k2[i] + DP_A53 * k3[i] + DP_A54 * k4[i])
    DP_STAGE(k6, t1,
             DP_A61 * k1[i] + DP_A62 * k2[i] + DP_A63 * k3[i] + DP_A64 * k4[i] +
                 DP_A65 * k5[i])
#undef DP_STAGE
    for (i = 0; i < n; ++i)
        x1[i] = x[i] + h * (DP_A71 * k1[i] + DP_A73 * k3[i] + DP_A74 * k4[i] +
                            DP_A75 * k5[i] + DP_A76 * k6[i]);
    if (first_nonfinite(n, x1, &it->bad_index)) {
        s = ODE_NOT_FINITE;
        goto done;
    }
    s = rhs(it, t1, x1, k7);
    if (s != ODE_OK)
        goto done;
    /* k6 = f(t1, y) with y the 6th stage's argument, k7 = f(t1, x1) */
    it->h_lambda = lambda_estimate(it->sys->n_block, h, k7, k6, x1, y);
    for (i = 0; i < n; ++i)
        e[i] = h * (DP_E1 * k1[i] + DP_E3 * k3[i] + DP_E4 * k4[i] +
                    DP_E5 * k5[i] + DP_E6 * k6[i] + DP_E7 * k7[i]);
    *err = error_norm(it, x, x1, e);
done:
    *finite = s != ODE_NOT_FINITE;
    return s == ODE_NOT_FINITE ? ODE_OK : s;
}

/* DOP853: stages k2..k12 and y in work (12 n), the solution x1 and, if the
 * error is at most 1 (the step will be accepted), k13 = f(t1, x1). */
WIDE_CLONES
static int dop853_trial(Integrator *it, double t, double h, double t1,
                        const double *x, const double *k1, double *work,
                        double *x1, double *k13, double *err, int *finite)
{
    size_t i, n = it->sys->n, ne = it->sys->n_error;
    double *k2 = work, *k3 = k2 + n, *k4 = k3 + n, *k5 = k4 + n, *k6 = k5 + n,
           *k7 = k6 + n, *k8 = k7 + n, *k9 = k8 + n, *k10 = k9 + n,
           *k11 = k10 + n, *k12 = k11 + n, *y = k12 + n;
    double err5 = 0.0, err3 = 0.0, den, y12_dist = 0.0;
    int s;
#define D8_STAGE(out, time, expr)                                              \
    for (i = 0; i < n; ++i)                                                    \
        y[i] = x[i] + h * (expr);                                              \
    s = rhs(it, time, y, out);                                                 \
    if (s != ODE_OK)                                                           \
        goto done;
    D8_STAGE(k2, t + D8_C[1] * h, D8_A2_1 * k1[i])
    D8_STAGE(k3, t + D8_C[2] * h, D8_A3_1 * k1[i] + D8_A3_2 * k2[i])
    D8_STAGE(k4, t + D8_C[3] * h, D8_A4_1 * k1[i] + D8_A4_3 * k3[i])
    D8_STAGE(k5, t + D8_C[4] * h,
             D8_A5_1 * k1[i] + D8_A5_3 * k3[i] + D8_A5_4 * k4[i])
    D8_STAGE(k6, t + D8_C[5] * h,
             D8_A6_1 * k1[i] + D8_A6_4 * k4[i] + D8_A6_5 * k5[i])
    D8_STAGE(k7, t + D8_C[6] * h,
             D8_A7_1 * k1[i] + D8_A7_4 * k4[i] + D8_A7_5 * k5[i] +
                 D8_A7_6 * k6[i])
    D8_STAGE(k8, t + D8_C[7] * h,
             D8_A8_1 * k1[i] + D8_A8_4 * k4[i] + D8_A8_5 * k5[i] +
                 D8_A8_6 * k6[i] + D8_A8_7 * k7[i])
    D8_STAGE(k9, t + D8_C[8] * h,
             D8_A9_1 * k1[i] + D8_A9_4 * k4[i] + D8_A9_5 * k5[i] +
                 D8_A9_6 * k6[i] + D8_A9_7 * k7[i] + D8_A9_8 * k8[i])
    D8_STAGE(k10, t + D8_C[9] * h,
             D8_A10_1 * k1[i] + D8_A10_4 * k4[i] + D8_A10_5 * k5[i] +
                 D8_A10_6 * k6[i] + D8_A10_7 * k7[i] + D8_A10_8 * k8[i] +
                 D8_A10_9 * k9[i])
    D8_STAGE(k11, t + D8_C[10] * h,
             D8_A11_1 * k1[i] + D8_A11_4 * k4[i] + D8_A11_5 * k5[i] +
                 D8_A11_6 * k6[i] + D8_A11_7 * k7[i] + D8_A11_8 * k8[i] +
                 D8_A11_9 * k9[i] + D8_A11_10 * k10[i])
    D8_STAGE(k12, t1,
             D8_A12_1 * k1[i] + D8_A12_4 * k4[i] + D8_A12_5 * k5[i] +
                 D8_A12_6 * k6[i] + D8_A12_7 * k7[i] + D8_A12_8 * k8[i] +
                 D8_A12_9 * k9[i] + D8_A12_10 * k10[i] + D8_A12_11 * k11[i])
#undef D8_STAGE
    /* y = the weighted sum of the stages (b . k), kept for the 3rd-order estimator */
    for (i = 0; i < n; ++i) {
        const double y12 = y[i]; /* the 12th stage's argument, for h |lambda| */
        y[i] = D8_A13_1 * k1[i] + D8_A13_6 * k6[i] + D8_A13_7 * k7[i] +
               D8_A13_8 * k8[i] + D8_A13_9 * k9[i] + D8_A13_10 * k10[i] +
               D8_A13_11 * k11[i] + D8_A13_12 * k12[i];
        x1[i] = x[i] + h * y[i];
        if (i < it->sys->n_block)
            y12_dist += (x1[i] - y12) * (x1[i] - y12);
    }
    if (first_nonfinite(n, x1, &it->bad_index)) {
        s = ODE_NOT_FINITE;
        goto done;
    }
    for (i = 0; i < ne; ++i) {
        double sk = atol_of(it, i) + it->set->rtol * larger(fabs(x[i]), fabs(x1[i]));
        double e5 = (D8_E5_1 * k1[i] + D8_E5_6 * k6[i] + D8_E5_7 * k7[i] +
                     D8_E5_8 * k8[i] + D8_E5_9 * k9[i] + D8_E5_10 * k10[i] +
                     D8_E5_11 * k11[i] + D8_E5_12 * k12[i]) / sk;
        double e3 = (y[i] - D8_BHH_1 * k1[i] - D8_BHH_9 * k9[i] -
                     D8_BHH_12 * k12[i]) / sk;
        err5 = larger(err5, fabs(e5));
        err3 = larger(err3, fabs(e3));
    }
    /* dop853.f's combination of the two estimators' norms.  Combined per
     * state instead, a 3rd-order estimate passing through 0 makes the result
     * jump with h: its apparent order came out 6 to 15 (not 8) on chain
     * N = 4, and a third of the steps were rejected */
    den = err5 * err5 + 0.01 * err3 * err3;
    *err = den > 0.0 ? fabs(h) * err5 * err5 / sqrt(den) : 0.0;
    it->h_lambda = -1.0;
    if (*err <= 1.0) {
        s = rhs(it, t1, x1, k13);
        if (s == ODE_OK && y12_dist > 0.0) { /* k12 = f(t1, y12), k13 = f(t1, x1) */
            double d = 0.0;
            for (i = 0; i < it->sys->n_block; ++i)
                d += (k13[i] - k12[i]) * (k13[i] - k12[i]);
            it->h_lambda = fabs(h) * sqrt(d / y12_dist);
        }
    } else {
        s = ODE_OK;
    }
done:
    *finite = s != ODE_NOT_FINITE;
    return s == ODE_NOT_FINITE ? ODE_OK : s;
}

/* Add gh * B_j v to the sensitivity blocks u[nb..n) for every j at once,
 * v = u[0..nb) (a stage's solved state increment): B_j v is the sensitivity
 * part of (df/dx) [v; 0], the model's exact directional derivative.  (A
 * forward difference of f instead, measured on the loader, left the
 * sensitivities to the pivot position x_A 21x cs_rtol off at 1e-10.)
 * vx, dv: n doubles of scratch. */
static int add_sensitivity_coupling(Integrator *it, double t, const double *x,
                                    double gh, double *u, double *vx, double *dv)
{
    const OdeSystem *sys = it->sys;
    size_t i, n = sys->n, nb = sys->n_block;
    memcpy(vx, u, nb * sizeof(double));
    memset(vx + nb, 0, (n - nb) * sizeof(double));
    if (sys->directional(sys->user, t, x, vx, dv) != ODE_OK)
        return ODE_MODEL_ERROR;
    for (i = nb; i < n; ++i)
        u[i] += gh * dv[i];
    return ODE_OK;
}

/* ft = df/dt at (t, x) from f = f(t, x), a forward difference with the step
 * of Hairer's RODAS, sqrt(eps max(1e-5, |t|)).  ODE_OK, ODE_MODEL_ERROR, or
 * ODE_FAILED (logged) if it is not finite. */
static int time_derivative(Integrator *it, double t, const double *x,
                           const double *f, double *ft)
{
    size_t i, n = it->sys->n;
    double dt = sqrt(DBL_EPSILON * fmax(1e-5, fabs(t)));
    int s;
    dt = (t + dt) - t; /* the step as represented */
    s = rhs(it, t + dt, x, ft);
    if (s == ODE_NOT_FINITE) {
        it->sys->log(it->sys->user,
                     "der(%s) is not finite at t=%.17g (for df/dt, a step "
                     "%g past the accepted point)",
                     it->sys->names[it->bad_index], t + dt, dt);
        return ODE_FAILED;
    }
    if (s != ODE_OK)
        return s;
    for (i = 0; i < n; ++i)
        ft[i] = (ft[i] - f[i]) / dt;
    return ODE_OK;
}

/* ft: df/dt at (t, x), or NULL (autonomous) */
WIDE_CLONES
static int rosw_trial(Integrator *it, double t, double h, double t1, const double *x,
                      const double *f, const double *ft, const double *J,
                      double *work, int *piv, double *x1, double *err, int *finite)
{
    const OdeSystem *sys = it->sys;
    size_t i, j, b, n = sys->n, nb = sys->n_block;
    double *u[4], *y, *fy, *LU, gh = RW_GAMMA * h;
    int stage, s = ODE_OK, info;
    u[0] = work;
    for (stage = 1; stage < 4; ++stage)
        u[stage] = u[stage - 1] + n;
    y = u[3] + n;
    fy = y + n;
    LU = fy + n;

    /* W = I - gamma h J, once per trial, for every block */
    for (i = 0; i < nb * nb; ++i)
        LU[i] = -gh * J[i];
    for (i = 0; i < nb; ++i)
        LU[i * nb + i] += 1.0;
    it->stats->lu_decompositions++;
    info = dense_lu_factor((int)nb, LU, piv, 1e-14);
    if (info >= 0) {
        sys->log(sys->user,
                 "the Rosenbrock matrix I - gamma*h*J is singular at t=%.17g "
                 "(step size h=%g, no pivot for %s)", t, h, sys->names[info]);
        return ODE_FAILED;
    }
    for (stage = 0; stage < 4; ++stage) {
        const double *fs = f;
        if (stage > 0) {
            for (i = 0; i < n; ++i) {
                double yi = x[i];
                for (j = 0; j < (size_t)stage; ++j)
                    yi += RW_A[stage][j] * u[j][i];
                y[i] = yi;
            }
            s = rhs(it, stage == 3 ? t1 : t + RW_ALPHA[stage] * h, y, fy);
            if (s != ODE_OK)
                goto done;
            fs = fy;
        }
        for (i = 0; i < n; ++i) {
            double r = fs[i];
            for (j = 0; j < (size_t)stage; ++j)
                r += RW_C[stage][j] / h * u[j][i];
            if (ft != NULL)
                r += RW_GAMMA_SUM[stage] * h * ft[i];
            u[stage][i] = gh * r;
        }
        dense_lu_solve((int)nb, LU, piv, u[stage]); /* the model states */
        if (it->set->sensitivity_coupling && n > nb && sys->directional != NULL) {
            s = add_sensitivity_coupling(it, t, x, gh, u[stage], y, fy);
            if (s != ODE_OK)
                goto done;
        }
        for (b = nb; b < n; b += nb)
            dense_lu_solve((int)nb, LU, piv, u[stage] + b);
    }
    for (i = 0; i < n; ++i) {
        double xi = x[i], ei = 0.0;
        for (j = 0; j < 4; ++j) {
            xi += RW_M[j] * u[j][i];
            ei += (RW_M[j] - RW_MHAT[j]) * u[j][i];
        }
        x1[i] = xi;
        y[i] = ei;
    }
    if (first_nonfinite(n, x1, &it->bad_index)) {
        s = ODE_NOT_FINITE;
        goto done;
    }
    *err = error_norm(it, x, x1, y);
done:
    *finite = s != ODE_NOT_FINITE;
    return s == ODE_NOT_FINITE ? ODE_OK : s;
}

/* ---- driver ------------------------------------------------------------- */

/* What both drivers do first: the integrator's context and f at the start. */
static int driver_start(Integrator *it, const OdeSystem *sys, const OdeSettings *set,
                        OdeStatistics *stats, double t, const double *x, double *f,
                        int *f_valid)
{
    it->sys = sys;
    it->set = set;
    it->stats = stats;
    it->bad = 0;
    it->bad_index = 0;
    it->h_lambda = -1.0;
    return derivative_at(it, t, x, f, f_valid);
}

static void log_step_underflow(const Integrator *it, double t, double h)
{
    if (it->bad)
        it->sys->log(it->sys->user,
                     "step size underflow at t=%.17g (h=%g): the derivative of "
                     "%s is not finite for every step tried", t, h,
                     it->sys->names[it->bad_index]);
    else
        it->sys->log(it->sys->user,
                     "step size underflow at t=%.17g (h=%g): the error "
                     "estimate stays above the tolerance", t, h);
}

size_t ode_work_size(size_t n, size_t n_block)
{
    /* all: x1, k7 (2n) first; then DOPRI: k2..k6, y, e (7n); ROS: u1..u4, y,
     * fy (6n), LU, J, df/dt (n); DOP853: k2..k12, y (12n) */
    size_t ros = 10 * n + 2 * n_block * n_block, dop853 = 14 * n;
    return (ros > dop853 ? ros : dop853) + 1;
}

size_t ode_iwork_size(size_t n_block) { return n_block + 1; }

/* out = the interpolant's polynomial at theta (theta1 = 1 - theta) */
WIDE_CLONES
static void dense_polynomial(size_t n, const double *c, double theta,
                             double theta1, double *out)
{
    const double *c0 = c, *c1 = c0 + n, *c2 = c1 + n, *c3 = c2 + n,
                 *c4 = c3 + n, *c5 = c4 + n, *c6 = c5 + n, *c7 = c6 + n;
    size_t i;
    /* c5..c7 are 0 for the methods of lower order: the same value as their
     * 5-term form, bit for bit */
    for (i = 0; i < n; ++i)
        out[i] = c0[i] +
                 theta * (c1[i] +
                          theta1 * (c2[i] +
                                    theta * (c3[i] +
                                             theta1 * (c4[i] +
                                                       theta * (c5[i] +
                                                                theta1 * (c6[i] +
                                                                          theta * c7[i]))))));
}

void ode_dense_evaluate(const OdeDense *d, size_t n, double t, double *out)
{
    double theta = d->h > 0.0 ? (t - d->t_old) / d->h : 1.0;
    theta = fmin(1.0, fmax(0.0, theta));
    dense_polynomial(n, d->c, theta, 1.0 - theta, out);
}

/* The interpolant of an accepted step from (t, x, f) to x1 over h.  DOPRI:
 * stages k2..k6 in `stages` (the trial's scratch), k7 = f(t + h, x1); the
 * Rosenbrock method completes c3 later (needs f at the new point). */
WIDE_CLONES
static void dense_start(OdeDense *d, int rosenbrock, size_t n, double t,
                        double h, const double *x, const double *x1,
                        const double *f, const double *stages,
                        const double *k7)
{
    double *c0 = d->c, *c1 = c0 + n, *c2 = c1 + n, *c3 = c2 + n, *c4 = c3 + n;
    const double *k3 = stages + n, *k4 = k3 + n, *k5 = k4 + n, *k6 = k5 + n;
    size_t i;
    d->t_old = t;
    d->h = h;
    for (i = 0; i < n; ++i) {
        double diff = x1[i] - x[i], b = h * f[i] - diff;
        c0[i] = x[i];
        c1[i] = diff;
        c2[i] = b;
        if (rosenbrock) {
            c3[i] = c4[i] = 0.0;
        } else {
            c3[i] = diff - h * k7[i] - b;
            c4[i] = h * (DP_D1 * f[i] + DP_D3 * k3[i] + DP_D4 * k4[i] +
                         DP_D5 * k5[i] + DP_D6 * k6[i] + DP_D7 * k7[i]);
        }
    }
    memset(c4 + n, 0, 3 * n * sizeof(double)); /* c5..c7: a 5-term interpolant */
}

/* DOP853's interpolant of order 7 (Hairer's contd8) of an accepted step from
 * (t, x, k1 = f) to (t + h, x1, k13): three more stages k14..k16 (into the
 * slots of k2..k4, which it does not need).  ODE_OK, ODE_MODEL_ERROR, or
 * ODE_FAILED (logged) if a stage is not finite. */
WIDE_CLONES
static int dop853_dense(Integrator *it, OdeDense *d, double t, double h,
                        const double *x, const double *x1, const double *k1,
                        double *stages, const double *k13)
{
    size_t i, n = it->sys->n;
    double *k14 = stages, *k15 = k14 + n, *k16 = k15 + n;
    const double *k6 = stages + 4 * n, *k7 = k6 + n, *k8 = k7 + n,
                 *k9 = k8 + n, *k10 = k9 + n, *k11 = k10 + n, *k12 = k11 + n;
    double *y = stages + 11 * n;
    double *c0 = d->c, *c1 = c0 + n, *c2 = c1 + n, *c3 = c2 + n, *c4 = c3 + n,
           *c5 = c4 + n, *c6 = c5 + n, *c7 = c6 + n;
    int s;
    d->t_old = t;
    d->h = h;
    for (i = 0; i < n; ++i) {
        double diff = x1[i] - x[i], b = h * k1[i] - diff;
        c0[i] = x[i];
        c1[i] = diff;
        c2[i] = b;
        c3[i] = diff - h * k13[i] - b;
        c4[i] = D8_D5_1 * k1[i] + D8_D5_6 * k6[i] + D8_D5_7 * k7[i] +
                D8_D5_8 * k8[i] + D8_D5_9 * k9[i] + D8_D5_10 * k10[i] +
                D8_D5_11 * k11[i] + D8_D5_12 * k12[i] + D8_D5_13 * k13[i];
        c5[i] = D8_D6_1 * k1[i] + D8_D6_6 * k6[i] + D8_D6_7 * k7[i] +
                D8_D6_8 * k8[i] + D8_D6_9 * k9[i] + D8_D6_10 * k10[i] +
                D8_D6_11 * k11[i] + D8_D6_12 * k12[i] + D8_D6_13 * k13[i];
        c6[i] = D8_D7_1 * k1[i] + D8_D7_6 * k6[i] + D8_D7_7 * k7[i] +
                D8_D7_8 * k8[i] + D8_D7_9 * k9[i] + D8_D7_10 * k10[i] +
                D8_D7_11 * k11[i] + D8_D7_12 * k12[i] + D8_D7_13 * k13[i];
        c7[i] = D8_D8_1 * k1[i] + D8_D8_6 * k6[i] + D8_D8_7 * k7[i] +
                D8_D8_8 * k8[i] + D8_D8_9 * k9[i] + D8_D8_10 * k10[i] +
                D8_D8_11 * k11[i] + D8_D8_12 * k12[i] + D8_D8_13 * k13[i];
    }
#define D8_DENSE_STAGE(out, c, expr)                                            \
    for (i = 0; i < n; ++i)                                                     \
        y[i] = x[i] + h * (expr);                                               \
    s = rhs(it, t + (c) * h, y, out);                                           \
    if (s == ODE_NOT_FINITE)                                                    \
        it->sys->log(it->sys->user,                                             \
                     "der(%s) is not finite at t=%.17g (a stage of the dense "  \
                     "output of the step from t=%.17g)",                        \
                     it->sys->names[it->bad_index], t + (c) * h, t);            \
    if (s != ODE_OK)                                                            \
        return s == ODE_NOT_FINITE ? ODE_FAILED : s;
    D8_DENSE_STAGE(k14, D8_C[13],
                   D8_A14_1 * k1[i] + D8_A14_7 * k7[i] + D8_A14_8 * k8[i] +
                       D8_A14_9 * k9[i] + D8_A14_10 * k10[i] +
                       D8_A14_11 * k11[i] + D8_A14_12 * k12[i] +
                       D8_A14_13 * k13[i])
    D8_DENSE_STAGE(k15, D8_C[14],
                   D8_A15_1 * k1[i] + D8_A15_6 * k6[i] + D8_A15_7 * k7[i] +
                       D8_A15_8 * k8[i] + D8_A15_11 * k11[i] +
                       D8_A15_12 * k12[i] + D8_A15_13 * k13[i] +
                       D8_A15_14 * k14[i])
    D8_DENSE_STAGE(k16, D8_C[15],
                   D8_A16_1 * k1[i] + D8_A16_6 * k6[i] + D8_A16_7 * k7[i] +
                       D8_A16_8 * k8[i] + D8_A16_9 * k9[i] +
                       D8_A16_13 * k13[i] + D8_A16_14 * k14[i] +
                       D8_A16_15 * k15[i])
#undef D8_DENSE_STAGE
    for (i = 0; i < n; ++i) {
        c4[i] = h * (c4[i] + D8_D5_14 * k14[i] + D8_D5_15 * k15[i] + D8_D5_16 * k16[i]);
        c5[i] = h * (c5[i] + D8_D6_14 * k14[i] + D8_D6_15 * k15[i] + D8_D6_16 * k16[i]);
        c6[i] = h * (c6[i] + D8_D7_14 * k14[i] + D8_D7_15 * k15[i] + D8_D7_16 * k16[i]);
        c7[i] = h * (c7[i] + D8_D8_14 * k14[i] + D8_D8_15 * k15[i] + D8_D8_16 * k16[i]);
    }
    return ODE_OK;
}

WIDE_CLONES
static int integrate_method(int method, const OdeSystem *sys, const OdeSettings *set,
                            double *t, double t_end, double t_limit, double *x, double *f,
                            int *f_valid, OdeHistory *history, OdeStatistics *stats,
                            OdeDense *dense, double *work, int *iwork)
{
    static const Controller dopri_control = {0.2 - 0.75 * 0.04, 0.04, 0.2, 10.0, 0.9};
    static const Controller rosw_control = {1.0 / 3.0 - 0.75 * 0.04, 0.04, 0.2,
                                            6.0, 0.9};
    /* dop853.f's defaults: no PI term (beta = 0), h / 3 <= h_new <= 6 h */
    /* dop853.f's limits (h / 3 <= h_new <= 6 h) with a PI term: beta = 0.05
     * (dop853.f: 0) cut the rejected steps on the chains from 20 % to 8 % and
     * the right-hand sides at matched error by 5-10 % */
    static const Controller dop853_control = {1.0 / 8.0 - 0.2 * 0.05, 0.05, 0.333, 6.0, 0.9};
    const int rosenbrock = method == ODE_ROSENBROCK, dop853 = method == ODE_DOP853;
    const Controller *control = rosenbrock ? &rosw_control
                                : dop853   ? &dop853_control
                                           : &dopri_control;
    size_t n = sys->n, nb = sys->n_block;
    /* work: [x1 | k7 | trial scratch | J | df/dt] */
    double *x1 = work, *k7 = x1 + n, *scratch = k7 + n;
    double *J = work + 9 * n + nb * nb; /* after the ROS scratch's LU */
    double *ft = sys->time_dependent ? J + nb * nb : NULL;
    double hmax = set->max_step > 0.0 ? set->max_step : INFINITY;
    double h = history->h_next, t0 = *t;
    int attempts = 0, last_rejected = 0, jacobian_valid = 0, s;
    Integrator it;

    if (!(t_end > *t))
        return ODE_OK;
    if (!(t_limit > t_end))
        t_limit = t_end;
    s = driver_start(&it, sys, set, stats, *t, x, f, f_valid);
    if (s != ODE_OK)
        return s;
    if (!(h > 0.0)) {
        if (set->initial_step > 0.0) {
            h = set->initial_step;
        } else {
            s = starting_step(&it, *t, t_limit, hmax, x, f,
                              rosenbrock ? 3.0 : dop853 ? 8.0 : 5.0, x1, k7, &h);
            if (s != ODE_OK)
                return s;
        }
    }
    if (!(history->err_prev > 0.0))
        history->err_prev = 1e-4;

    while (*t < t_end) {
        double remaining = t_limit - *t, wanted = fmin(h, hmax), err = 0.0;
        double hmin = 16.0 * DBL_EPSILON * fmax(fabs(*t), fabs(t_limit));
        int last = 0, finite = 1;
        h = wanted;
        if (1.01 * h >= remaining) { /* no sliver of a step left over */
            h = remaining;
            last = 1;
        }
        if (h < hmin || h <= 0.0) {
            log_step_underflow(&it, *t, h);
            history->h_next = wanted;
            return ODE_STEP_UNDERFLOW;
        }
        if (sys->budget != NULL && sys->budget(sys->budget_user, stats, *t)) {
            history->h_next = h;
            return ODE_BUDGET;
        }
        if (attempts >= set->max_steps) {
            /* what may help depends on the method in use, on what the model
             * offers and on whether the steps were stability-limited */
            const int stiff = !rosenbrock && ode_stiff(history->stiff_steps, stats->stability_limited_steps, stats->steps);
            const char *hint =
                rosenbrock ? "the tolerance may be too tight (cs_rtol), the motion "
                             "too fast or unstable for this design, or the limit "
                             "too low for this communication step"
                : stiff && sys->jacobian != NULL
                    ? "the problem is stiff: the explicit method's steps were "
                      "limited by its stability, not by the tolerance "
                      "(cs_solver = Rosenbrock steps past that limit)"
                : stiff
                    ? "the problem is stiff: the explicit method's steps were "
                      "limited by its stability, not by the tolerance (this "
                      "FMU has no Rosenbrock method: use Model Exchange with "
                      "an implicit solver such as CVode)"
                : "the tolerance may be too tight (cs_rtol), the motion too "
                  "fast for this design, or the limit too low for this "
                  "communication step (the steps were not stability-limited: "
                  "the problem is not stiff)";
            sys->log(sys->user,
                     "%d steps (the limit per communication step, "
                     "cs_max_steps) did not get from t=%.17g to t=%.17g: "
                     "reached t=%.17g with step size %g; %s",
                     set->max_steps, t0, t_end, *t, h, hint);
            history->h_next = h;
            return stiff ? ODE_STIFF : ODE_STEP_LIMIT;
        }
        ++attempts;

        if (rosenbrock) {
            s = derivative_at(&it, *t, x, f, f_valid);
            if (s != ODE_OK)
                return s;
            if (!jacobian_valid) {
                size_t bad;
                stats->jacobian_evaluations++;
                if (sys->jacobian(sys->user, *t, x, J) != ODE_OK)
                    return ODE_MODEL_ERROR;
                if (first_nonfinite(nb * nb, J, &bad)) {
                    sys->log(sys->user,
                             "the state Jacobian d der(%s) / d %s is not "
                             "finite at t=%.17g", sys->names[bad / nb],
                             sys->names[bad % nb], *t);
                    return ODE_FAILED;
                }
                if (ft != NULL) {
                    s = time_derivative(&it, *t, x, f, ft);
                    if (s != ODE_OK)
                        return s;
                }
                jacobian_valid = 1;
            }
            s = rosw_trial(&it, *t, h, last ? t_limit : *t + h, x, f, ft, J,
                           scratch, iwork, x1, &err, &finite);
        } else if (dop853) {
            s = dop853_trial(&it, *t, h, last ? t_limit : *t + h, x, f, scratch,
                             x1, k7, &err, &finite);
        } else {
            s = dopri_trial(&it, *t, h, last ? t_limit : *t + h, x, f, scratch,
                            x1, k7, &err, &finite);
        }
        if (s != ODE_OK)
            return s;

        if (!finite) {
            it.bad = 1;
            stats->rejected_steps++;
            last_rejected = 1;
            h *= 0.25;
            continue;
        }
        it.bad = 0;
        if (err <= 1.0) {
            double h_new = accepted_step(control, h, err, history->err_prev);
            double t1 = last ? t_limit : *t + h;
            if (last_rejected)
                h_new = fmin(h_new, h);
            if (last && wanted > h_new)
                h_new = wanted; /* clipped to the limit: keep the step size */
            if (dop853) {
                /* its interpolant costs 3 right-hand sides: only where the
                 * caller will interpolate, a step that ends past t_end */
                if (dense != NULL && t1 > t_end) {
                    s = dop853_dense(&it, dense, *t, t1 - *t, x, x1, f, scratch, k7);
                    if (s != ODE_OK)
                        return s;
                }
            } else if (dense != NULL && t1 >= t_end) { /* the call's last step */
                dense_start(dense, rosenbrock, n, *t, t1 - *t, x, x1, f,
                            scratch, k7);
            }
            if (!rosenbrock && it.h_lambda >= 0.0) { /* stiffness detection */
                /* both counts saturate: they stay in [0, ODE_*_STEPS] */
                if (it.h_lambda > (dop853 ? ODE_DOP853_BOUNDARY : ODE_DOPRI_BOUNDARY)) {
                    stats->stability_limited_steps++;
                    if (history->stiff_steps < ODE_STIFF_STEPS)
                        history->stiff_steps++;
                    history->nonstiff_steps = 0;
                } else if (history->nonstiff_steps < ODE_NONSTIFF_STEPS &&
                           ++history->nonstiff_steps == ODE_NONSTIFF_STEPS) {
                    history->stiff_steps = 0;
                }
            }
            stats->steps++;
            *t = t1;
            memcpy(x, x1, n * sizeof(double));
            if (rosenbrock) {
                *f_valid = 0; /* evaluated at the start of the next step */
            } else {
                memcpy(f, k7, n * sizeof(double)); /* FSAL */
                *f_valid = 1;
            }
            jacobian_valid = 0;
            history->err_prev = fmax(err, 1e-4);
            last_rejected = 0;
            h = h_new;
            if (sys->accept != NULL && sys->accept(sys->user, *t, x) != ODE_OK) {
                history->h_next = h;
                return ODE_MODEL_ERROR;
            }
        } else {
            stats->rejected_steps++;
            last_rejected = 1;
            h = rejected_step(control, h, err);
        }
    }
    history->h_next = h;
    if (dense != NULL && rosenbrock) {
        /* complete the cubic Hermite interpolant with f at the new point
         * (which the next step needs anyway) */
        double *c1 = dense->c + n, *c2 = c1 + n, *c3 = c2 + n;
        size_t i;
        s = derivative_at(&it, *t, x, f, f_valid);
        if (s != ODE_OK)
            return s;
        for (i = 0; i < n; ++i)
            c3[i] = c1[i] - dense->h * f[i] - c2[i];
    }
    return ODE_OK;
}

int ode_integrate(int method, const OdeSystem *sys, const OdeSettings *set,
                  double *t, double t_end, double t_limit, double *x, double *f,
                  int *f_valid, OdeHistory *history, OdeStatistics *stats,
                  OdeDense *dense, double *work, int *iwork)
{
    /* the clones are static (WIDE_CLONES); this is the exported entry */
    return integrate_method(method, sys, set, t, t_end, t_limit, x, f, f_valid,
                            history, stats, dense, work, iwork);
}

/* ---- Adams-Bashforth-Moulton, variable order and step ----------------------
 * Shampine & Gordon's STEP (1975) in PECE form: predict with the Adams-
 * Bashforth formula of order k, evaluate, test the local error of the
 * Adams-Moulton corrector of order k + 1 estimated from the difference,
 * correct, evaluate.  Modified divided differences phi (column i = 1..k+2 at
 * phi + (i - 1) n) make the formulas exact for variable steps; the order
 * follows the error estimates at orders k - 2 .. k + 1 (as long as the step
 * has been constant long enough for them to be meaningful), and the step
 * doubles, stays, or shrinks by 0.5 to 0.9 -- changing it rarely keeps the
 * constant-step coefficients.  STEP's 2-norm sums are max norms here (as in
 * error_norm).  A non-finite stage rejects the step as an error would, with
 * the step / 4.  STEP's vector operations are done in its order but fused
 * into few passes over the states (the helpers below say how): on small
 * models they cost as much as the evaluations. */

/* |gamma*_k|, k = 1..13: the Adams-Moulton error constants (STEP's gstr) */
static const double AB_GSTAR[ODE_ADAMS_MAX_ORDER + 2] = {
    0.0, 0.5, 0.083333333333333333, 0.041666666666666667,
    0.026388888888888889, 0.01875, 0.014269179894179894,
    0.011367394179894180, 0.0093565365961199295, 0.0078925540123456790,
    0.0067858499846347069, 0.0059240564123376623, 0.0052366932579502851,
    0.0046774984070422650};

#define AB_PHI(phi, n, i) ((phi) + (size_t)((i) - 1) * (n))

/* STEP's block 1: the coefficients of this step's formulas (psi, alpha,
 * beta, sig, v, g) from the step size h and the last ones. */
static void adams_coefficients(OdeAdams *a, double h)
{
    const int k = a->k, kp1 = k + 1, kp2 = k + 2;
    int i, iq, ns, nsp1;
    double temp1;
    if (h != a->h_old)
        a->ns = 0;
    if (a->ns <= a->k_old)
        a->ns++;
    ns = a->ns;
    nsp1 = ns + 1;
    if (k < ns)
        return; /* a constant step for long enough: nothing changes */
    a->beta[ns] = 1.0;
    a->alpha[ns] = 1.0 / (double)ns;
    temp1 = h * (double)ns;
    a->sig[nsp1] = 1.0;
    for (i = nsp1; i <= k; ++i) {
        double temp2 = a->psi[i - 1];
        a->psi[i - 1] = temp1;
        a->beta[i] = a->beta[i - 1] * a->psi[i - 1] / temp2;
        temp1 = temp2 + h;
        a->alpha[i] = h / temp1;
        a->sig[i + 1] = (double)i * a->alpha[i] * a->sig[i];
    }
    a->psi[k] = temp1;
    if (ns <= 1) {
        for (iq = 1; iq <= k; ++iq) {
            a->v[iq] = 1.0 / (double)(iq * (iq + 1));
            a->w[iq] = a->v[iq];
        }
    } else {
        if (k > a->k_old) { /* the order was raised: the diagonal of v */
            a->v[k] = 1.0 / (double)(k * kp1);
            for (i = 1; i <= ns - 2; ++i)
                a->v[k - i] -= a->alpha[i + 1] * a->v[k - i + 1];
        }
        for (iq = 1; iq <= kp1 - ns; ++iq) {
            a->v[iq] -= a->alpha[ns] * a->v[iq + 1];
            a->w[iq] = a->v[iq];
        }
        a->g[nsp1] = a->w[1];
    }
    for (i = ns + 2; i <= kp1; ++i) {
        /* w[iq + 1] carried in a register (see ode_adams_evaluate) */
        const double alpha = a->alpha[i - 1];
        double next = a->w[1];
        for (iq = 1; iq <= kp2 - i; ++iq) {
            const double current = next;
            next = a->w[iq + 1];
            a->w[iq] = current - alpha * next;
        }
        a->g[i] = a->w[1];
    }
}

/* One column of STEP's prediction, from the highest down: the column (plus
 * the pending difference e, if any) scaled by beta, its term of the
 * Adams-Bashforth sum p, and the predicted difference (plus the column above,
 * already predicted).  On the last column (x given) p becomes the predicted
 * solution x + h p.  The operations are STEP's, in its order, only fused. */
WIDE_CLONES
static void adams_predict_column(size_t n, double *pi, const double *pi1,
                                 const double *e, double beta, double g,
                                 double *p, const double *x, double h)
{
    size_t l;
    if (e != NULL && x != NULL) {
        for (l = 0; l < n; ++l) {
            const double q = (pi[l] + e[l]) * beta;
            p[l] = x[l] + h * (p[l] + g * q);
            pi[l] = q + pi1[l];
        }
    } else if (e != NULL) {
        for (l = 0; l < n; ++l) {
            const double q = (pi[l] + e[l]) * beta;
            p[l] += g * q;
            pi[l] = q + pi1[l];
        }
    } else if (x != NULL) {
        for (l = 0; l < n; ++l) {
            const double q = pi[l] * beta;
            p[l] = x[l] + h * (p[l] + g * q);
            pi[l] = q + pi1[l];
        }
    } else {
        for (l = 0; l < n; ++l) {
            const double q = pi[l] * beta;
            p[l] += g * q;
            pi[l] = q + pi1[l];
        }
    }
}

/* adams_predict_column for two columns in one pass, upper (column i, above
 * it pi1) then lower (i - 1), with the same pending difference e (or none)
 * and neither the last: the per-element operations and their order are
 * those of two calls, with p and e loaded once */
WIDE_CLONES
static void adams_predict_pair(size_t n, double *restrict upper, double *restrict lower,
                               const double *restrict pi1, const double *restrict e,
                               double beta_upper, double g_upper, double beta_lower,
                               double g_lower, double *restrict p)
{
    size_t l;
    if (e != NULL) {
        for (l = 0; l < n; ++l) {
            const double qu = (upper[l] + e[l]) * beta_upper,
                         ql = (lower[l] + e[l]) * beta_lower, u = qu + pi1[l];
            p[l] = (p[l] + g_upper * qu) + g_lower * ql;
            upper[l] = u;
            lower[l] = ql + u;
        }
    } else {
        for (l = 0; l < n; ++l) {
            const double qu = upper[l] * beta_upper, ql = lower[l] * beta_lower,
                         u = qu + pi1[l];
            p[l] = (p[l] + g_upper * qu) + g_lower * ql;
            upper[l] = u;
            lower[l] = ql + u;
        }
    }
}

/* Max-norm loops over finite, non-negative values vectorize only if the
 * compiler may take a comparison-and-select for a max instruction, which it
 * does under "no NaN, no signed zero": true of these values, and a max is
 * exact, so the results are the same bit for bit.  GCC only (a per-function
 * option); other compilers run the same loops unvectorized. */
#if defined(__GNUC__) && !defined(__clang__) && !defined(__INTEL_COMPILER)
#define MAX_NORM_LOOP \
    WIDE_CLONES __attribute__((optimize("finite-math-only", "no-signed-zeros")))
#else
#define MAX_NORM_LOOP
#endif

/* the largest of v[0..n) (all finite, >= 0; 0 if none) */
MAX_NORM_LOOP static double largest(size_t n, const double *v)
{
    double m = 0.0;
    size_t l;
    for (l = 0; l < n; ++l)
        m = v[l] > m ? v[l] : m;
    return m;
}

/* The local errors of a step at orders k, k - 1, k - 2 (as if the steps had
 * been constant), unscaled, from the corrector's difference fp - p1 and the
 * columns pk, pkm1 (max norms weighted by rw, into errors[0..2]), and the
 * corrected solution x1 = p + gk1 (fp - p1): one pass. */
MAX_NORM_LOOP static void adams_error_pass(size_t n, size_t ne, const double *restrict fp,
                                           const double *restrict p1,
                                           const double *restrict pk,
                                           const double *restrict pkm1,
                                           const double *restrict p,
                                           const double *restrict rw, double gk1,
                                           double *restrict x1, double *errors)
{
    double e0 = 0.0, e1 = 0.0, e2 = 0.0;
    size_t l;
    for (l = 0; l < ne; ++l) {
        const double d0 = fabs(fp[l] - p1[l]) * rw[l],
                     d1 = fabs(pk[l] + fp[l] - p1[l]) * rw[l],
                     d2 = fabs(pkm1[l] + fp[l] - p1[l]) * rw[l];
        e0 = d0 > e0 ? d0 : e0;
        e1 = d1 > e1 ? d1 : e1;
        e2 = d2 > e2 ? d2 : e2;
        x1[l] = p[l] + gk1 * (fp[l] - p1[l]);
    }
    for (l = ne; l < n; ++l)
        x1[l] = p[l] + gk1 * (fp[l] - p1[l]);
    errors[0] = e0;
    errors[1] = e1;
    errors[2] = e2;
}

/* The Adams method's reciprocal error weight of a state of size |x| */
static double adams_weight(double rtol, double atol_scale, double nominal, double x)
{
    return 1.0 / (rtol * (atol_scale * nominal + fabs(x)));
}

/* STEP's block 4 on an accepted step in one pass: the new differences
 * (pk1 = f1 - phi_1, pk2 = pk1 - pk2), the new point taken into x, f and the
 * reciprocal error weights rw, and the weighted differences |pk2| rw (at the
 * old weights) into werr for the error estimate at order k + 1.  restrict:
 * the arrays are distinct, which lets the loop vectorize. */
WIDE_CLONES
static void adams_accept_pass(size_t n, size_t ne, const double *restrict p1,
                              const double *restrict f1, const double *restrict x1,
                              double *restrict pk1, double *restrict pk2,
                              double *restrict x, double *restrict f,
                              double *restrict rw, double *restrict werr,
                              const double *restrict nominal, double rtol,
                              double atol_scale)
{
    size_t l;
    for (l = 0; l < ne; ++l) {
        const double d = f1[l] - p1[l], d2 = d - pk2[l];
        pk1[l] = d;
        pk2[l] = d2;
        werr[l] = fabs(d2) * rw[l];
        x[l] = x1[l];
        f[l] = f1[l];
        rw[l] = adams_weight(rtol, atol_scale, nominal[l], x1[l]);
    }
    for (l = ne; l < n; ++l) {
        const double d = f1[l] - p1[l];
        pk1[l] = d;
        pk2[l] = d - pk2[l];
        x[l] = x1[l];
        f[l] = f1[l];
    }
}

/* STEP's block 3: undo the prediction of a rejected step (phi and psi back
 * to the last accepted point, any pending difference included). */
static void adams_restore(OdeAdams *a, double *phi, size_t n, double h)
{
    int i;
    size_t l;
    for (i = 1; i <= a->k; ++i) {
        double *pi = AB_PHI(phi, n, i);
        const double *pi1 = AB_PHI(phi, n, i + 1), r = 1.0 / a->beta[i];
        for (l = 0; l < n; ++l)
            pi[l] = r * (pi[l] - pi1[l]);
    }
    for (i = 2; i <= a->k; ++i)
        a->psi[i - 1] = a->psi[i] - h;
}

/* out += c0 (c_j + e) + c1 (c_{j-1} + e) + ... for m = 1..4 columns from c_j
 * = top down (each a column below the last; e NULL: none), added to out in
 * that order: one pass over out for up to four columns */
WIDE_CLONES
static void adams_interpolation_pass(size_t n, int m, double *restrict out,
                                     const double *restrict top,
                                     const double *restrict e, double c0,
                                     double c1, double c2, double c3)
{
    const double *restrict q0 = top;
    size_t l;
    if (m == 4) {
        const double *restrict q1 = top - n, *restrict q2 = top - 2 * n,
                               *restrict q3 = top - 3 * n;
        if (e != NULL) {
            for (l = 0; l < n; ++l)
                out[l] = (((out[l] + c0 * (q0[l] + e[l])) + c1 * (q1[l] + e[l])) +
                          c2 * (q2[l] + e[l])) + c3 * (q3[l] + e[l]);
        } else {
            for (l = 0; l < n; ++l)
                out[l] = (((out[l] + c0 * q0[l]) + c1 * q1[l]) + c2 * q2[l]) + c3 * q3[l];
        }
        return;
    }
    if (e != NULL) {
        for (l = 0; l < n; ++l)
            out[l] += c0 * (q0[l] + e[l]);
    } else {
        for (l = 0; l < n; ++l)
            out[l] += c0 * q0[l];
    }
    if (m > 1) /* the rest one at a time (at most two more) */
        adams_interpolation_pass(n, m - 1, out, top - n, e, c1, c2, c3, 0.0);
}

WIDE_CLONES
static void adams_evaluate(const OdeAdams *a, const double *phi, size_t n,
                           double t_now, const double *x, double t, double *out)
{
    /* INTRP: the interpolating polynomial of the last step, of order k_old.
     * Called at every communication point: one division per order, 1/i
     * from a table */
    static const double inverse[ODE_ADAMS_MAX_ORDER + 2] = {
        0.0, 1.0, 1.0 / 2, 1.0 / 3, 1.0 / 4, 1.0 / 5, 1.0 / 6, 1.0 / 7,
        1.0 / 8, 1.0 / 9, 1.0 / 10, 1.0 / 11, 1.0 / 12, 1.0 / 13};
    double g[ODE_ADAMS_MAX_ORDER + 2], w[ODE_ADAMS_MAX_ORDER + 2];
    const double hi = t - t_now;
    const int ki = a->k_old + 1;
    double term = 0.0;
    int i, j;
    size_t l;
    for (i = 1; i <= ki; ++i)
        w[i] = inverse[i];
    g[1] = 1.0;
    for (j = 2; j <= ki; ++j) {
        const double r = 1.0 / a->psi[j - 1], gamma = (hi + term) * r,
                     eta = hi * r;
        /* w[i + 1] carried in a register: written as w[i] = gamma w[i] -
         * eta w[i + 1], the loop vectorizes into loads that straddle the
         * last pass's stores, which stalls on every pass (most of the cost
         * of a communication point on a small model) */
        double next = w[1];
        for (i = 1; i <= ki + 1 - j; ++i) {
            const double current = next;
            next = w[i + 1];
            w[i] = gamma * current - eta * next;
        }
        g[j] = w[1];
        term = a->psi[j - 1];
    }
    {
        const double *pc = AB_PHI(phi, n, ki);
        const double gk = hi * g[ki];
        for (l = 0; l < n; ++l)
            out[l] = gk * pc[l];
    }
    /* the columns from ki - 1 down, four to a pass over out (the sum in
     * INTRP's order); with a pending difference, a column as STEP has it is
     * the stored one plus column ki */
    {
        const double *e = a->pending ? AB_PHI(phi, n, ki) : NULL;
        for (j = ki - 1; j >= 1; j -= 4) {
            const int m = j >= 4 ? 4 : j;
            adams_interpolation_pass(n, m, out, AB_PHI(phi, n, j), e, hi * g[j],
                                     m > 1 ? hi * g[j - 1] : 0.0,
                                     m > 2 ? hi * g[j - 2] : 0.0,
                                     m > 3 ? hi * g[j - 3] : 0.0);
        }
    }
    for (l = 0; l < n; ++l)
        out[l] += x[l];
}

void ode_adams_evaluate(const OdeAdams *a, const double *phi, size_t n,
                        double t_now, const double *x, double t, double *out)
{
    adams_evaluate(a, phi, n, t_now, x, t, out);
}

const char *ode_adams_invalid(const OdeAdams *a, const double *phi, size_t n)
{
    int i;
    size_t l;
    if (a->started != 0 && a->started != 1)
        return "its start flag is neither 0 nor 1";
    if (!a->started)
        return NULL;
    if (!(a->k >= 1 && a->k <= ODE_ADAMS_MAX_ORDER && a->k_old >= 0 &&
          a->k_old <= ODE_ADAMS_MAX_ORDER && a->ns >= 0 &&
          a->ns <= ODE_ADAMS_MAX_ORDER + 1 && (a->phase1 == 0 || a->phase1 == 1)))
        return "its order, step count or phase is out of range";
    if (!(a->pending == 0 ||
          (a->pending == 1 && a->k_old >= 1 && abs(a->k - a->k_old) <= 1)))
        return "its pending-difference flag is neither 0 nor 1 after a step "
               "(whose order is within one of the next)";
    if (!(isfinite(a->h) && a->h > 0.0 && isfinite(a->h_old) && a->h_old >= 0.0 &&
          (a->k_old == 0) == (a->h_old == 0.0)))
        return "its step sizes are not positive and finite";
    for (i = 1; i <= ODE_ADAMS_MAX_ORDER + 1; ++i) {
        if (!(isfinite(a->psi[i]) && isfinite(a->alpha[i]) &&
              isfinite(a->beta[i]) && isfinite(a->sig[i]) &&
              isfinite(a->v[i]) && isfinite(a->w[i]) && isfinite(a->g[i])))
            return "a coefficient is not finite";
    }
    for (i = 1; i <= a->k_old; ++i) {
        if (!(a->psi[i] > 0.0))
            return "its step-size sums psi are not positive";
    }
    for (l = 0; l < (size_t)((a->k > a->k_old ? a->k : a->k_old) + 2) * n; ++l) {
        if (!isfinite(phi[l]))
            return "a divided difference is not finite";
    }
    return NULL;
}

/* STEP's starting step: order 1, and (unless the caller gives the first
 * step, h_first > 0) a step whose Euler error the derivative's size suggests
 * is within the tolerance, at most h_max. */
static void adams_start(Integrator *it, OdeAdams *a, double *phi, const double *x,
                        const double *f, double h_first, double h_max)
{
    size_t i, n = it->sys->n;
    double sum = 0.0, h = h_first > 0.0 ? fmin(h_first, h_max) : h_max;
    for (i = 0; i < it->sys->n_error; ++i)
        sum = fmax(sum, fabs(f[i]) / (atol_of(it, i) + it->set->rtol * fabs(x[i])));
    if (!(h_first > 0.0) && 1.0 < 16.0 * sum * h * h)
        h = 0.25 * sqrt(1.0 / sum);
    memcpy(AB_PHI(phi, n, 1), f, n * sizeof(double));
    memset(AB_PHI(phi, n, 2), 0, n * sizeof(double));
    memset(a, 0, sizeof *a);
    a->started = 1;
    a->k = 1;
    a->k_old = 0;
    a->ns = 0;
    a->phase1 = 1;
    a->h = h;
    a->h_old = 0.0;
    a->g[1] = 1.0;
    a->g[2] = 0.5;
    a->sig[1] = 1.0;
}

WIDE_CLONES
static int adams_integrate(const OdeSystem *sys, const OdeSettings *set, double *t,
                           double t_end, double t_limit, double *x, double *f,
                           int *f_valid, OdeAdams *a, double *phi,
                           OdeStatistics *stats, double *work)
{
    const size_t n = sys->n, ne = sys->n_error;
    /* work: predicted p, its derivative fp, corrected x1, its derivative f1,
     * reciprocal error weights rw */
    double *p = work, *fp = p + n, *x1 = fp + n, *f1 = x1 + n, *rw = f1 + n;
    const double hmax = set->max_step > 0.0 ? set->max_step : INFINITY;
    const double t0 = *t;
    int attempts = 0, failures = 0, s;
    size_t l;
    Integrator it;

    if (!(t_end > *t))
        return ODE_OK;
    if (!(t_limit > t_end))
        t_limit = t_end;
    s = driver_start(&it, sys, set, stats, *t, x, f, f_valid);
    if (s != ODE_OK)
        return s;
    if (!a->started)
        adams_start(&it, a, phi, x, f, set->initial_step, fmin(t_limit - *t, hmax));
    /* reciprocal error weights at x (renewed with every accepted step) */
    for (l = 0; l < ne; ++l)
        rw[l] = adams_weight(set->rtol, set->atol_scale, sys->nominal[l], x[l]);

    while (*t < t_end) {
        const int k = a->k, kp1 = k + 1, kp2 = k + 2;
        const double remaining = t_limit - *t;
        const double hmin = 16.0 * DBL_EPSILON * fmax(fabs(*t), fabs(t_limit));
        const double wanted = fmin(a->h, hmax);
        double h = wanted, t1, erk, erkm1 = 0.0, erkm2 = 0.0, err;
        int knew = k, i;
        if (1.01 * h >= remaining) /* no sliver of a step left over */
            h = remaining;
        if (h < hmin || h <= 0.0) {
            log_step_underflow(&it, *t, h);
            return ODE_STEP_UNDERFLOW;
        }
        if (sys->budget != NULL && sys->budget(sys->budget_user, stats, *t)) {
            a->h = h;
            return ODE_BUDGET;
        }
        if (attempts >= set->max_steps) {
            sys->log(sys->user,
                     "%d steps (the limit per communication step, "
                     "cs_max_steps) did not get from t=%.17g to t=%.17g: "
                     "reached t=%.17g with step size %g; the tolerance may be "
                     "too tight (cs_rtol), the motion too fast for this "
                     "design, or the limit too low for this communication "
                     "step (the Adams method does not detect stiffness: "
                     "Dormand-Prince and DOP853 do)",
                     set->max_steps, t0, t_end, *t, h);
            a->h = h;
            return ODE_STEP_LIMIT;
        }
        ++attempts;
        adams_coefficients(a, h);
        /* predict: phi to phi*, the Adams-Bashforth sum into p, with the
         * last accepted step's difference e (column k_old + 1) added to
         * columns 1..k_old on the way (a->pending).  The order moves by at
         * most one after a step.  With the order kept, e is column k + 1,
         * which moves to k + 2; with it changed, its column is overwritten or
         * reused, and fp (free until the evaluation) holds a copy. */
        {
            const double *e = NULL;
            double *pk1 = AB_PHI(phi, n, kp1), *pk2 = AB_PHI(phi, n, kp2);
            if (a->pending && k != a->k_old) {
                memcpy(fp, AB_PHI(phi, n, a->k_old + 1), n * sizeof(double));
                e = fp;
            }
            if (e != NULL && kp1 <= a->k_old) { /* k = k_old - 1 */
                for (l = 0; l < n; ++l)
                    pk2[l] = pk1[l] + e[l];
            } else {
                memcpy(pk2, pk1, n * sizeof(double));
            }
            if (a->pending && k == a->k_old)
                e = pk2;
            memset(pk1, 0, n * sizeof(double));
            memset(p, 0, n * sizeof(double));
            for (i = k; i >= 1; --i) {
                const double *ei = i <= a->k_old ? e : NULL;
                /* two columns at once unless column 1 (p's last term) is one
                 * of them or only the lower one takes e (i = k_old + 1) */
                if (i >= 3 && (i - 1 <= a->k_old ? e : NULL) == ei) {
                    adams_predict_pair(n, AB_PHI(phi, n, i), AB_PHI(phi, n, i - 1),
                                       AB_PHI(phi, n, i + 1), ei,
                                       i > a->ns ? a->beta[i] : 1.0, a->g[i],
                                       i - 1 > a->ns ? a->beta[i - 1] : 1.0, a->g[i - 1],
                                       p);
                    --i;
                } else {
                    adams_predict_column(n, AB_PHI(phi, n, i), AB_PHI(phi, n, i + 1), ei,
                                         i > a->ns ? a->beta[i] : 1.0, a->g[i], p,
                                         i == 1 ? x : NULL, h);
                }
            }
            a->pending = 0;
        }
        t1 = h == remaining ? t_limit : *t + h;
        if (first_nonfinite(n, p, &it.bad_index)) {
            s = ODE_NOT_FINITE;
        } else {
            s = rhs(&it, t1, p, fp);
            if (s == ODE_MODEL_ERROR)
                return s;
        }
        erk = 0.0;
        err = INFINITY;
        if (s == ODE_OK) {
            /* the local errors at orders k, k - 1, k - 2 (as if the steps had
             * been constant) from the corrector's difference fp - phi_1, and
             * the corrected solution x1 (kept if the step is accepted), in
             * one pass; for k < 3 the unused sums run over column 1 */
            const double *p1 = AB_PHI(phi, n, 1), *pk = AB_PHI(phi, n, k);
            const double *pkm1 = k >= 2 ? AB_PHI(phi, n, k - 1) : p1;
            double errors[3];
            adams_error_pass(n, ne, fp, p1, pk, pkm1, p, rw, h * a->g[kp1], x1, errors);
            erkm2 = k >= 3 ? h * a->sig[k - 1] * AB_GSTAR[k - 2] * errors[2] : 0.0;
            erkm1 = k >= 2 ? h * a->sig[k] * AB_GSTAR[k - 1] * errors[1] : 0.0;
            err = h * errors[0] * (a->g[k] - a->g[kp1]);
            erk = h * errors[0] * a->sig[kp1] * AB_GSTAR[k];
            if (k >= 3 && fmax(erkm1, erkm2) <= erk)
                knew = k - 1;
            else if (k == 2 && erkm1 <= 0.5 * erk)
                knew = k - 1;
        }
        if (s == ODE_OK && err <= 1.0) {
            /* evaluate at the corrected solution (a non-finite result still
             * rejects the step) */
            if (first_nonfinite(n, x1, &it.bad_index)) {
                s = ODE_NOT_FINITE;
            } else {
                s = rhs(&it, t1, x1, f1);
                if (s == ODE_MODEL_ERROR)
                    return s;
            }
        }
        if (s != ODE_OK || err > 1.0) { /* rejected: STEP's block 3 */
            double factor = 0.5;
            it.bad = s != ODE_OK;
            stats->rejected_steps++;
            a->phase1 = 0;
            adams_restore(a, phi, n, h);
            if (it.bad) {
                factor = 0.25;
            } else if (++failures >= 3) {
                /* from the third failure of a step on: order 1, and from the
                 * fourth the step its error estimate asks for */
                knew = 1;
                if (failures > 3 && 0.5 < 0.25 * erk)
                    factor = sqrt(0.5 / erk);
            }
            a->k = knew;
            a->h = factor * h;
            a->ns = 0;
            continue;
        }
        it.bad = 0;
        /* accepted: STEP's block 4 in one pass with taking the new point into
         * x, f and the error weights, and the error at order k + 1; adding
         * the difference to columns 1..k is left to the next prediction */
        a->k_old = k;
        a->h_old = h;
        adams_accept_pass(n, ne, AB_PHI(phi, n, 1), f1, x1, AB_PHI(phi, n, kp1),
                          AB_PHI(phi, n, kp2), x, f, rw, fp, sys->nominal, set->rtol,
                          set->atol_scale);
        a->pending = 1;
        /* the order of the next step */
        if (knew == k - 1 || k == ODE_ADAMS_MAX_ORDER)
            a->phase1 = 0;
        if (a->phase1) {
            a->k = kp1;
            erk = 0.0;
        } else if (knew == k - 1) {
            a->k = k - 1;
            erk = erkm1;
        } else if (kp1 <= a->ns) {
            /* the error at order k + 1, reliable after k + 1 constant steps
             * (the weighted differences are in fp) */
            const double erkp1 = h * AB_GSTAR[kp1] * largest(ne, fp);
            if (k > 1) {
                if (erkm1 <= fmin(erk, erkp1)) {
                    a->k = k - 1;
                    erk = erkm1;
                } else if (erkp1 < erk && k < ODE_ADAMS_MAX_ORDER) {
                    a->k = kp1;
                    erk = erkp1;
                }
            } else if (erkp1 < 0.5 * erk) {
                a->k = kp1;
                erk = erkp1;
            }
        }
        /* the next step: double, keep, or shrink by 0.5 .. 0.9 */
        if (a->phase1 || 0.5 >= erk * (double)(2L << a->k)) {
            a->h = 2.0 * h;
        } else if (0.5 >= erk) {
            a->h = h;
        } else {
            const double r = pow(0.5 / erk, 1.0 / (double)(a->k + 1));
            a->h = h * fmax(0.5, fmin(0.9, r));
        }
        /* clipped to the limit without the error asking for less: keep the
         * step size (as the Runge-Kutta driver does) */
        if (h < wanted && a->h >= h)
            a->h = fmax(a->h, wanted);
        failures = 0;
        stats->steps++;
        *t = t1;
        *f_valid = 1;
        if (sys->accept != NULL && sys->accept(sys->user, *t, x) != ODE_OK)
            return ODE_MODEL_ERROR;
    }
    return ODE_OK;
}

int ode_adams_integrate(const OdeSystem *sys, const OdeSettings *set, double *t,
                        double t_end, double t_limit, double *x, double *f,
                        int *f_valid, OdeAdams *a, double *phi,
                        OdeStatistics *stats, double *work)
{
    return adams_integrate(sys, set, t, t_end, t_limit, x, f, f_valid, a, phi,
                           stats, work);
}
