/* The compiled core of gal_ppl.ccg.chart_fast's chart: the same spans, candidates, cuts and
 * tie order as the Python path (fast_chart, _root_candidates, _scored_roots), over
 * integer-coded categories, logical forms and attribute-constant sets (a 64-bit mask per
 * parse). Logical forms are ids of the form store (Terms, below), which makes a combinator
 * step's form itself (memoised here by the forms' ids) and leaves the cases it does not write
 * to Python (the `step` callback); Python makes the combinators of a pair of categories
 * (`rules`) and a root form's score (`root`). See gal_ppl/ccg/chart_core.py, which codes the
 * inputs and decodes the nodes, and gal_ppl/ccg/chart_forms.py, which codes the forms.
 *
 * Scores are summed in exactly the Python path's order (IEEE double arithmetic, no
 * -ffast-math), candidates are compared by (-score, slot) as Python compares its tuples. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* ------------------------------------------------------------------ uint64 -> int64 map */
#define EMPTY_KEY UINT64_MAX

typedef struct {
    uint64_t *keys;
    int64_t *vals;
    size_t cap, len;
} Map;

static uint64_t mix64(uint64_t x) {
    x += 0x9e3779b97f4a7c15ULL;
    x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
    x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
    return x ^ (x >> 31);
}

static int map_init(Map *m, size_t cap) {
    m->keys = malloc(cap * sizeof(uint64_t));
    m->vals = malloc(cap * sizeof(int64_t));
    if (!m->keys || !m->vals) {
        free(m->keys);
        free(m->vals);
        m->keys = NULL;
        m->vals = NULL;
        return -1;
    }
    memset(m->keys, 0xff, cap * sizeof(uint64_t));
    m->cap = cap;
    m->len = 0;
    return 0;
}

static void map_free(Map *m) {
    free(m->keys);
    free(m->vals);
    m->keys = NULL;
    m->vals = NULL;
    m->cap = m->len = 0;
}

static int64_t *map_find(Map *m, uint64_t key) {
    size_t mask = m->cap - 1, h = (size_t)mix64(key) & mask;
    while (m->keys[h] != EMPTY_KEY) {
        if (m->keys[h] == key) return &m->vals[h];
        h = (h + 1) & mask;
    }
    return NULL;
}

static int map_put(Map *m, uint64_t key, int64_t val) {
    if (2 * (m->len + 1) > m->cap) {
        Map bigger;
        if (map_init(&bigger, m->cap * 2) < 0) return -1;
        for (size_t k = 0; k < m->cap; k++)
            if (m->keys[k] != EMPTY_KEY) map_put(&bigger, m->keys[k], m->vals[k]);
        map_free(m);
        *m = bigger;
    }
    size_t mask = m->cap - 1, h = (size_t)mix64(key) & mask;
    while (m->keys[h] != EMPTY_KEY) {
        if (m->keys[h] == key) {
            m->vals[h] = val;
            return 0;
        }
        h = (h + 1) & mask;
    }
    m->keys[h] = key;
    m->vals[h] = val;
    m->len++;
    return 0;
}

/* room for `need` items of `item` bytes at *v (capacity *cap, doubling from `first`); -1: no memory */
static int reserve(void **v, size_t *cap, size_t need, size_t item, size_t first) {
    if (need <= *cap) return 0;
    size_t c = *cap ? 2 * *cap : first;
    while (c < need) c *= 2;
    void *got = realloc(*v, c * item);
    if (!got) return -1;
    *v = got;
    *cap = c;
    return 0;
}

/* ------------------------------------------------------------------ logical forms in C */
/* gal_ppl.logic's forms, hash-consed (equal forms are one id) so that a combinator step
 * (category.apply_lf / compose_lf: canonical(f(a)), canonical(λv.f(g(v)))) is made here
 * without a Python call: reduce._normal's normal-order pass, then reduce._canon's renaming by
 * depth and and/or tidying, operands sorted by their Python repr (reduce.sort_key), which is
 * made here byte for byte. Where the Python code would do what is not written here (rename a
 * binder that a substitution would capture, bound variables deeper than the base names, a
 * base name among the form's constants or free variables, the step budget) the step is
 * T_FALLBACK and Python makes it (chart_core._Codes.step). */
enum { K_VAR, K_CONST, K_LAM, K_EXISTS, K_APP, K_AND, K_OR, K_NOT };
#define T_FALLBACK (-2)
#define T_ERROR (-3)
#define T_MAX_STEPS 10000

typedef struct {
    int32_t kind, a, b;   /* VAR/CONST: name id, type id; LAM/EXISTS: variable, body; APP: function; NOT: operand */
    int32_t type;         /* type id; -1: ill-typed */
    int32_t nargs, next;  /* APP/AND/OR: operand count; the next term with the same hash */
    int64_t args;         /* offset of the operands in the operand store */
    char *repr;           /* Python's repr (reduce.sort_key), made on first use */
    Py_ssize_t rlen;
} Term;

typedef struct {
    int32_t name, arg, ret;  /* a base type: its name id (arg, ret -1); a function type: name -1 */
    char *str;               /* str(type): "e", "<e,<c,t>>" */
    Py_ssize_t slen;
} TypeRec;

typedef struct {  /* (held by Core: its methods term, info, type, ... read and write it) */
    Term *t;
    size_t nt, ct;
    int32_t *av;
    size_t na, ca;
    Map index;           /* content hash -> the newest term with it (older ones through Term.next) */
    TypeRec *ty;
    size_t nty, cty;
    Map tindex;          /* type key -> type id */
    PyObject *names;     /* list of str, by name id */
    PyObject *name_ids;  /* dict str -> name id */
    char **nrepr;        /* repr of each name, UTF-8 */
    Py_ssize_t *nrlen;
    size_t cnr;
    int32_t t_type, v_name, pool_e[6], pool_f[4];
} Terms;

typedef struct {
    int32_t *v;
    size_t len, cap;
} I32;

static int i32_push(I32 *x, int32_t v) {
    if (reserve((void **)&x->v, &x->cap, x->len + 1, sizeof(int32_t), 16) < 0) return -1;
    x->v[x->len++] = v;
    return 0;
}

static char *dup_bytes(const char *s, Py_ssize_t n) {
    char *out = malloc((size_t)n + 1);
    if (out) {
        memcpy(out, s, (size_t)n);
        out[n] = 0;
    }
    return out;
}

/* the id of name `s` (a str), made on first sight with its repr */
static int32_t terms_name(Terms *T, PyObject *s) {
    PyObject *got = PyDict_GetItemWithError(T->name_ids, s);
    if (got) return (int32_t)PyLong_AsLong(got);
    if (PyErr_Occurred()) return T_ERROR;
    Py_ssize_t k = PyList_GET_SIZE(T->names), n;
    if ((size_t)k == T->cnr) {
        size_t cap = T->cnr ? 2 * T->cnr : 64;
        char **r = realloc(T->nrepr, cap * sizeof(char *));
        if (!r) return (PyErr_NoMemory(), T_ERROR);
        T->nrepr = r;
        Py_ssize_t *l = realloc(T->nrlen, cap * sizeof(Py_ssize_t));
        if (!l) return (PyErr_NoMemory(), T_ERROR);
        T->nrlen = l;
        T->cnr = cap;
    }
    PyObject *rep = PyObject_Repr(s);
    if (!rep) return T_ERROR;
    const char *u = PyUnicode_AsUTF8AndSize(rep, &n);
    char *copy = u ? dup_bytes(u, n) : NULL;
    Py_DECREF(rep);
    if (!copy) return (PyErr_Occurred() ? 0 : (PyErr_NoMemory(), 0), T_ERROR);
    PyObject *id = PyLong_FromSsize_t(k);
    if (!id || PyDict_SetItem(T->name_ids, s, id) < 0 || PyList_Append(T->names, s) < 0) {
        Py_XDECREF(id);
        free(copy);
        return T_ERROR;
    }
    Py_DECREF(id);
    T->nrepr[k] = copy;
    T->nrlen[k] = n;
    return (int32_t)k;
}

static int32_t terms_cname(Terms *T, const char *s) {
    PyObject *o = PyUnicode_FromString(s);
    if (!o) return T_ERROR;
    int32_t k = terms_name(T, o);
    Py_DECREF(o);
    return k;
}

/* the id of the base type named `name` (arg, ret ignored) or, name < 0, of <arg,ret> */
static int32_t terms_type(Terms *T, int32_t name, int32_t arg, int32_t ret) {
    uint64_t key = name >= 0 ? ((uint64_t)1 << 63) | (uint32_t)name : ((uint64_t)(uint32_t)arg << 32) | (uint32_t)ret;
    int64_t *got = map_find(&T->tindex, key);
    if (got) return (int32_t)*got;
    if (reserve((void **)&T->ty, &T->cty, T->nty + 1, sizeof(TypeRec), 64) < 0) return (PyErr_NoMemory(), T_ERROR);
    TypeRec r = {name, name >= 0 ? -1 : arg, name >= 0 ? -1 : ret, NULL, 0};
    if (name >= 0) {
        Py_ssize_t n;
        const char *u = PyUnicode_AsUTF8AndSize(PyList_GET_ITEM(T->names, name), &n);
        if (!u) return T_ERROR;
        r.str = dup_bytes(u, n);
        r.slen = n;
    } else {
        const TypeRec *a = &T->ty[arg], *b = &T->ty[ret];
        r.slen = a->slen + b->slen + 3;
        r.str = malloc((size_t)r.slen + 1);
        if (r.str) {
            r.str[0] = '<';
            memcpy(r.str + 1, a->str, (size_t)a->slen);
            r.str[1 + a->slen] = ',';
            memcpy(r.str + 2 + a->slen, b->str, (size_t)b->slen);
            r.str[2 + a->slen + b->slen] = '>';
            r.str[r.slen] = 0;
        }
    }
    if (!r.str) return (PyErr_NoMemory(), T_ERROR);
    int32_t k = (int32_t)T->nty;
    if (map_put(&T->tindex, key, k) < 0) {
        free(r.str);
        return (PyErr_NoMemory(), T_ERROR);
    }
    T->ty[T->nty++] = r;
    return k;
}

static inline const int32_t *targs(const Terms *T, int32_t e) { return T->av + T->t[e].args; }

/* the type of a new term (-1: ill-typed), as gal_ppl.logic.expr.type_of decides */
static int32_t type_of_new(Terms *T, int kind, int32_t a, int32_t b, const int32_t *args, int32_t nargs) {
    int32_t tt = T->t_type;
    switch (kind) {
    case K_VAR:
    case K_CONST:
        return b;
    case K_LAM: {
        int32_t bt = T->t[b].type;
        return bt < 0 ? -1 : terms_type(T, -1, T->t[a].type, bt);
    }
    case K_EXISTS:
        return T->t[b].type == tt ? tt : -1;
    case K_NOT:
        return T->t[a].type == tt ? tt : -1;
    case K_AND:
    case K_OR:
        for (int32_t k = 0; k < nargs; k++)
            if (T->t[args[k]].type != tt) return -1;
        return tt;
    default: {  /* K_APP */
        int32_t ty = T->t[a].type;
        for (int32_t k = 0; k < nargs; k++) {
            if (ty < 0 || T->ty[ty].name >= 0 || T->ty[ty].arg != T->t[args[k]].type) return -1;
            ty = T->ty[ty].ret;
        }
        return ty;
    }
    }
}

/* the id of the term (kind, a, b, args): made on first sight (T_ERROR: out of memory) */
static int32_t mk(Terms *T, int kind, int32_t a, int32_t b, const int32_t *args, int32_t nargs) {
    uint64_t h = mix64(((uint64_t)kind << 58) ^ ((uint64_t)(uint32_t)a << 29) ^ (uint64_t)(uint32_t)b ^
                       ((uint64_t)(uint32_t)nargs << 50));
    for (int32_t k = 0; k < nargs; k++) h = mix64(h ^ (uint32_t)args[k]);
    if (h == EMPTY_KEY) h = 0;
    int64_t *got = map_find(&T->index, h);
    int32_t head = got ? (int32_t)*got : -1;
    for (int32_t e = head; e >= 0; e = T->t[e].next) {
        const Term *x = &T->t[e];
        if (x->kind == kind && x->a == a && x->b == b && x->nargs == nargs &&
                (nargs == 0 || !memcmp(T->av + x->args, args, (size_t)nargs * sizeof(int32_t))))
            return e;
    }
    int32_t ty = type_of_new(T, kind, a, b, args, nargs);
    if (ty == T_ERROR) return T_ERROR;
    if (reserve((void **)&T->t, &T->ct, T->nt + 1, sizeof(Term), 1024) < 0 ||
            reserve((void **)&T->av, &T->ca, T->na + (size_t)nargs, sizeof(int32_t), 4096) < 0)
        return (PyErr_NoMemory(), T_ERROR);
    int32_t id = (int32_t)T->nt;
    if (map_put(&T->index, h, id) < 0) return (PyErr_NoMemory(), T_ERROR);
    Term x = {kind, a, b, ty, nargs, head, (int64_t)T->na, NULL, 0};
    if (nargs) memcpy(T->av + T->na, args, (size_t)nargs * sizeof(int32_t));
    T->na += (size_t)nargs;
    T->t[T->nt++] = x;
    return id;
}

/* --- the repr (reduce.sort_key), as gal_ppl.logic.expr.Expr.__repr__ writes it */
typedef struct {
    char *s;
    size_t len, cap;
} Buf;

static int buf_add(Buf *b, const char *s, size_t n) {
    if (reserve((void **)&b->s, &b->cap, b->len + n, 1, 128) < 0) return -1;
    memcpy(b->s + b->len, s, n);
    b->len += n;
    return 0;
}

static const char *const KIND_NAME[] = {"Var(", "Const(", "Lam(", "Exists(", "App(", "And(", "Or(", "Not("};

static int term_repr(Terms *T, int32_t e) {
    if (T->t[e].repr) return 0;
    int kind = T->t[e].kind;
    int32_t a = T->t[e].a, b = T->t[e].b, n = T->t[e].nargs;
    Buf out = {0};
    int bad = buf_add(&out, KIND_NAME[kind], strlen(KIND_NAME[kind]));
    if (kind == K_VAR || kind == K_CONST) {
        bad |= buf_add(&out, T->nrepr[a], (size_t)T->nrlen[a]) | buf_add(&out, ", ", 2) |
               buf_add(&out, T->ty[b].str, (size_t)T->ty[b].slen);
    } else if (kind == K_LAM || kind == K_EXISTS) {
        if (term_repr(T, a) < 0 || term_repr(T, b) < 0) bad = -1;
        else
            bad |= buf_add(&out, T->t[a].repr, (size_t)T->t[a].rlen) | buf_add(&out, ", ", 2) |
                   buf_add(&out, T->t[b].repr, (size_t)T->t[b].rlen);
    } else if (kind == K_NOT) {
        if (term_repr(T, a) < 0) bad = -1;
        else bad |= buf_add(&out, T->t[a].repr, (size_t)T->t[a].rlen);
    } else {  /* APP: "App(fn, (a,))"; AND, OR: "And((a, b))", "And(())" */
        if (kind == K_APP) {
            if (term_repr(T, a) < 0) bad = -1;
            else bad |= buf_add(&out, T->t[a].repr, (size_t)T->t[a].rlen) | buf_add(&out, ", ", 2);
        }
        bad |= buf_add(&out, "(", 1);
        for (int32_t k = 0; k < n && !bad; k++) {
            int32_t x = targs(T, e)[k];
            if (term_repr(T, x) < 0) bad = -1;
            else bad |= (k ? buf_add(&out, ", ", 2) : 0) | buf_add(&out, T->t[x].repr, (size_t)T->t[x].rlen);
        }
        bad |= buf_add(&out, n == 1 ? ",)" : ")", n == 1 ? 2 : 1);
    }
    bad |= buf_add(&out, ")", 1);
    if (bad) {
        free(out.s);
        if (!PyErr_Occurred()) PyErr_NoMemory();
        return -1;
    }
    T->t[e].repr = out.s;
    T->t[e].rlen = (Py_ssize_t)out.len;
    return 0;
}

/* --- reduce._subst, reduce._normal, reduce._canon over ids */
static int free_in(const Terms *T, int32_t v, int32_t e) {
    const Term *x = &T->t[e];
    switch (x->kind) {
    case K_VAR:
        return e == v;
    case K_CONST:
        return 0;
    case K_LAM:
    case K_EXISTS:
        return x->a != v && free_in(T, v, x->b);
    case K_NOT:
        return free_in(T, v, x->a);
    default:
        if (x->kind == K_APP && free_in(T, v, x->a)) return 1;
        for (int32_t k = 0; k < x->nargs; k++)
            if (free_in(T, v, T->av[x->args + k])) return 1;
        return 0;
    }
}

typedef int32_t (*Walk)(Terms *T, int32_t e, void *ctx);

/* `e` with `f` applied to each direct subterm (a binder's variable kept), as reduce._rebuild */
static int32_t rebuild(Terms *T, int32_t e, Walk f, void *ctx) {
    int kind = T->t[e].kind;
    int32_t a = T->t[e].a, b = T->t[e].b, n = T->t[e].nargs;
    if (kind == K_VAR || kind == K_CONST) return e;
    if (kind == K_LAM || kind == K_EXISTS) {
        int32_t body = f(T, b, ctx);
        return body < 0 ? body : mk(T, kind, a, body, NULL, 0);
    }
    if (kind == K_NOT) {
        int32_t x = f(T, a, ctx);
        return x < 0 ? x : mk(T, K_NOT, x, -1, NULL, 0);
    }
    int32_t local[16], *args = n <= 16 ? local : malloc((size_t)n * sizeof(int32_t));
    if (!args) return (PyErr_NoMemory(), T_ERROR);
    memcpy(args, targs(T, e), (size_t)n * sizeof(int32_t));  /* (the store moves as terms are made) */
    int32_t out = 0;
    if (kind == K_APP) {
        a = f(T, a, ctx);
        if (a < 0) out = a;
    }
    for (int32_t k = 0; k < n && out >= 0; k++) {
        args[k] = f(T, args[k], ctx);
        if (args[k] < 0) out = args[k];
    }
    if (out >= 0) out = mk(T, kind, kind == K_APP ? a : -1, -1, args, n);
    if (args != local) free(args);
    return out;
}

typedef struct {
    int32_t var, value;
} Subst;

static int32_t subst(Terms *T, int32_t e, void *ctx) {
    const Subst *s = ctx;
    int kind = T->t[e].kind;
    if (kind == K_VAR) return e == s->var ? s->value : e;
    if (kind == K_CONST) return e;
    if (kind == K_LAM || kind == K_EXISTS) {
        if (T->t[e].a == s->var) return e;
        if (free_in(T, T->t[e].a, s->value)) return T_FALLBACK;  /* Python renames the binder */
    }
    return rebuild(T, e, subst, ctx);
}

static int32_t normal(Terms *T, int32_t e, void *ctx) {
    int *budget = ctx;
    while (T->t[e].kind == K_APP) {
        I32 args = {0};
        int32_t head = T->t[e].a, out = 0;
        for (int32_t k = 0; k < T->t[e].nargs && out >= 0; k++)
            if (i32_push(&args, targs(T, e)[k]) < 0) out = T_ERROR;
        size_t first = 0;  /* args.v[first:] are the arguments left */
        while (out >= 0) {
            int hk = T->t[head].kind;
            if (hk == K_APP) {  /* f(a)(b) == f(a, b) */
                int32_t m = T->t[head].nargs;
                I32 more = {0};
                for (int32_t k = 0; k < m && out >= 0; k++)
                    if (i32_push(&more, targs(T, head)[k]) < 0) out = T_ERROR;
                for (size_t k = first; k < args.len && out >= 0; k++)
                    if (i32_push(&more, args.v[k]) < 0) out = T_ERROR;
                free(args.v);
                args = more;
                first = 0;
                head = T->t[head].a;
            } else if (hk == K_LAM) {
                if (--*budget < 0) {
                    out = T_FALLBACK;  /* Python raises: no normal form within the budget */
                    break;
                }
                Subst s = {T->t[head].a, args.v[first]};
                head = subst(T, T->t[head].b, &s);
                if (head < 0) out = head;
                first++;
                if (first == args.len) break;
            } else {
                int32_t app = mk(T, K_APP, head, -1, args.v + first, (int32_t)(args.len - first));
                free(args.v);
                return app < 0 ? app : rebuild(T, app, normal, ctx);
            }
        }
        free(args.v);
        if (out < 0) return out;
        e = head;  /* a redex's whole result: normalise it in turn */
    }
    return rebuild(T, e, normal, ctx);
}

typedef struct {
    I32 env;  /* (old variable, new variable) pairs in scope, innermost last */
    int depth;
} Canon;

static Terms *sort_terms;  /* the store the comparison reads (set around each qsort; the GIL is held) */

static int cmp_repr(const void *x, const void *y) {
    const Term *a = &sort_terms->t[*(const int32_t *)x], *b = &sort_terms->t[*(const int32_t *)y];
    size_t n = (size_t)(a->rlen < b->rlen ? a->rlen : b->rlen);
    int c = memcmp(a->repr, b->repr, n);
    return c ? c : (a->rlen > b->rlen) - (a->rlen < b->rlen);
}

static int32_t canon(Terms *T, int32_t e, void *ctx) {
    Canon *c = ctx;
    int kind = T->t[e].kind;
    if (kind == K_VAR) {
        for (size_t k = c->env.len; k >= 2; k -= 2)
            if (c->env.v[k - 2] == e) return c->env.v[k - 1];
        return e;
    }
    if (kind == K_LAM || kind == K_EXISTS) {
        int32_t var = T->t[e].a, body = T->t[e].b, vt = T->t[var].type;
        int is_fn = T->ty[vt].name < 0;
        if (c->depth >= (is_fn ? 4 : 6)) return T_FALLBACK;
        int32_t nv = mk(T, K_VAR, is_fn ? T->pool_f[c->depth] : T->pool_e[c->depth], vt, NULL, 0);
        if (nv < 0) return nv;
        if (i32_push(&c->env, var) < 0 || i32_push(&c->env, nv) < 0) return (PyErr_NoMemory(), T_ERROR);
        c->depth++;
        int32_t got = canon(T, body, ctx);
        c->depth--;
        c->env.len -= 2;
        return got < 0 ? got : mk(T, kind, nv, got, NULL, 0);
    }
    if (kind == K_AND || kind == K_OR) {
        int32_t n = T->t[e].nargs;
        I32 flat = {0};
        int32_t out = 0;
        for (int32_t k = 0; k < n && out >= 0; k++) {
            int32_t a = canon(T, targs(T, e)[k], ctx);
            if (a < 0) {
                out = a;
                break;
            }
            int32_t m = T->t[a].kind == kind ? T->t[a].nargs : 1;
            for (int32_t q = 0; q < m && out >= 0; q++) {
                int32_t b = T->t[a].kind == kind ? targs(T, a)[q] : a;
                if (T->t[b].kind == kind && T->t[b].nargs == 0) continue;  /* the identity element */
                int seen = 0;  /* (equal sort keys are equal terms: one id) */
                for (size_t r = 0; r < flat.len && !seen; r++) seen = flat.v[r] == b;
                if (!seen && (term_repr(T, b) < 0 || i32_push(&flat, b) < 0)) out = T_ERROR;
            }
        }
        if (out >= 0) {
            sort_terms = T;
            qsort(flat.v, flat.len, sizeof(int32_t), cmp_repr);
            out = flat.len == 1 ? flat.v[0] : mk(T, kind, -1, -1, flat.v, (int32_t)flat.len);
        }
        if (out == T_ERROR && !PyErr_Occurred()) PyErr_NoMemory();
        free(flat.v);
        return out;
    }
    return rebuild(T, e, canon, ctx);
}

/* whether a constant's or a free variable's name in `e` is one of the base names canon
 * gives bound variables (Python leaves those out of its pools: not written here) */
static int base_name_used(const Terms *T, int32_t e, I32 *bound) {
    const Term *x = &T->t[e];
    switch (x->kind) {
    case K_CONST:
    case K_VAR: {
        if (x->kind == K_VAR)
            for (size_t k = 0; k < bound->len; k++)
                if (bound->v[k] == e) return 0;
        for (int k = 0; k < 6; k++)
            if (x->a == T->pool_e[k]) return 1;
        for (int k = 0; k < 4; k++)
            if (x->a == T->pool_f[k]) return 1;
        return 0;
    }
    case K_LAM:
    case K_EXISTS: {
        if (i32_push(bound, x->a) < 0) return -1;
        int got = base_name_used(T, x->b, bound);
        bound->len--;
        return got;
    }
    case K_NOT:
        return base_name_used(T, x->a, bound);
    default:
        if (x->kind == K_APP) {
            int got = base_name_used(T, x->a, bound);
            if (got) return got;
        }
        for (int32_t k = 0; k < x->nargs; k++) {
            int got = base_name_used(T, T->av[x->args + k], bound);
            if (got) return got;
        }
        return 0;
    }
}

/* reduce.canonical(e) */
static int32_t canonical_id(Terms *T, int32_t e) {
    int budget = T_MAX_STEPS;
    int32_t nf = normal(T, e, &budget);
    if (nf < 0) return nf;
    I32 bound = {0};
    int used = base_name_used(T, nf, &bound);
    free(bound.v);
    if (used) return used < 0 ? (PyErr_NoMemory(), T_ERROR) : T_FALLBACK;
    Canon c = {{0}, 0};
    int32_t out = canon(T, nf, &c);
    free(c.env.v);
    return out;
}

/* category.apply_lf (op 0) or compose_lf (op 1) of forms f and x: a form id, -1 (the types do
 * not fit), T_FALLBACK (Python makes it) or T_ERROR (an exception is set) */
static int32_t terms_step(Terms *T, int op, int32_t f, int32_t x) {
    if (f < 0 || x < 0 || (size_t)f >= T->nt || (size_t)x >= T->nt) {
        PyErr_SetString(PyExc_IndexError, "terms: no such form");
        return T_ERROR;
    }
    int32_t ft = T->t[f].type, xt = T->t[x].type;
    if (ft < 0 || xt < 0 || T->ty[ft].name >= 0) return -1;
    int32_t e;
    if (op == 0) {
        if (T->ty[ft].arg != xt) return -1;
        e = mk(T, K_APP, f, -1, &x, 1);
    } else {
        if (T->ty[xt].name >= 0 || T->ty[xt].ret != T->ty[ft].arg) return -1;
        int32_t v = mk(T, K_VAR, T->v_name, T->ty[xt].arg, NULL, 0);
        if (v < 0) return v;
        int32_t gv = mk(T, K_APP, x, -1, &v, 1);
        if (gv < 0) return gv;
        int32_t body = mk(T, K_APP, f, -1, &gv, 1);
        if (body < 0) return body;
        e = mk(T, K_LAM, v, body, NULL, 0);
    }
    return e < 0 ? e : canonical_id(T, e);
}

/* --- the form store's start and end (Core's methods term, info, type, ... below code and read it) */
static void terms_free(Terms *T) {
    for (size_t k = 0; k < T->nt; k++) free(T->t[k].repr);
    for (size_t k = 0; k < T->nty; k++) free(T->ty[k].str);
    Py_ssize_t nn = T->names ? PyList_GET_SIZE(T->names) : 0;
    for (Py_ssize_t k = 0; k < nn; k++) free(T->nrepr[k]);
    free(T->t);
    free(T->av);
    free(T->ty);
    free(T->nrepr);
    free(T->nrlen);
    map_free(&T->index);
    map_free(&T->tindex);
    Py_CLEAR(T->names);
    Py_CLEAR(T->name_ids);
    T->t = NULL;
    T->av = NULL;
    T->ty = NULL;
    T->nrepr = NULL;
    T->nrlen = NULL;
    T->nt = T->ct = T->na = T->ca = T->nty = T->cty = T->cnr = 0;
}

static int terms_start(Terms *T) {
    static const char *const pe[6] = {"x", "y", "z", "u", "v", "w"}, *const pf[4] = {"f", "g", "h", "k"};
    T->names = PyList_New(0);
    T->name_ids = PyDict_New();
    if (!T->names || !T->name_ids) return -1;
    if (map_init(&T->index, 4096) < 0 || map_init(&T->tindex, 64) < 0) return (PyErr_NoMemory(), -1);
    int32_t t = terms_cname(T, "t");
    if (t < 0 || (T->t_type = terms_type(T, t, -1, -1)) < 0 || (T->v_name = terms_cname(T, "v_")) < 0) return -1;
    for (int k = 0; k < 6; k++)
        if ((T->pool_e[k] = terms_cname(T, pe[k])) < 0) return -1;
    for (int k = 0; k < 4; k++)
        if ((T->pool_f[k] = terms_cname(T, pf[k])) < 0) return -1;
    return 0;
}

static int check_term(Terms *T, long long k) {
    if (k < 0 || (size_t)k >= T->nt) {
        PyErr_Format(PyExc_IndexError, "terms: no form %lld", k);
        return -1;
    }
    return 0;
}

static int check_type(Terms *T, long long k) {
    if (k < 0 || (size_t)k >= T->nty) {
        PyErr_Format(PyExc_IndexError, "terms: no type %lld", k);
        return -1;
    }
    return 0;
}

/* ------------------------------------------------------------------ nodes and candidates */
/* the layout chart_core.py unpacks ("=dq10iQ", 64 bytes): keep the two in step */
typedef struct {
    double s;        /* score */
    int64_t slot;    /* creation position within the span */
    int32_t rule;    /* rule code (chart_core.RULES) */
    int32_t cat;     /* category id (-1: none) */
    int32_t lf;      /* form id */
    int32_t a, b;    /* children: node index, or -(1 + i*(n+1) + j) for the skip run i..j; -1 none */
    int32_t leaf;    /* a lexical item's index in the parse's leaves (-1 otherwise) */
    int32_t shared;  /* the children share an attribute constant */
    int32_t start, end, pad;
    uint64_t mask;   /* attribute constants, one bit each (per parse) */
} Cand;

#define R_LEX 0
#define R_SKIPR 2
#define R_LSKIP 3

typedef struct {
    int32_t rule, cat, op, left_fn;
} Rule;

typedef struct {
    int64_t *v;
    size_t len, cap;
} IntVec;

static int iv_push(IntVec *x, const int64_t *src, int64_t count) {
    if (reserve((void **)&x->v, &x->cap, x->len + (size_t)count, sizeof(int64_t), 64) < 0) return -1;
    memcpy(x->v + x->len, src, (size_t)count * sizeof(int64_t));
    x->len += count;
    return 0;
}


typedef struct {
    PyObject_HEAD
    Map rules;   /* (left cat << 32 | right cat) -> start << 8 | count in rule_list */
    Map steps;   /* op << 62 | f << 31 | x -> form id (-1: no form) */
    Rule *rule_list;
    size_t n_rules, cap_rules;
    int busy;
    Map roots;             /* form id -> root features (offset << 16 | count in root_store), -1: not <e,t> */
    long long root_gen;    /* the feature index the root memo is for (chart_core._Codes.root_gen) */
    IntVec root_store;     /* the root features of the forms memoised */
    Terms terms;           /* the forms the ids name, whose steps are made here */
} Core;

typedef struct {   /* one span's kept nodes: offsets into the parse's int buffer */
    int32_t cell, ncell;   /* node indices, best first */
    int32_t groups, ngroups;  /* (cat, nodes offset, count) triples, in the groups' order */
    int present;
} Span;

typedef struct {   /* the state of one parse */
    Core *core;
    int n, beam, max_words, allow_dup;
    double dup, dpos;
    double *skip;          /* n word skips */
    const int64_t *recs;   /* lexical items, REC fields each, by span (i * max_words + j - i - 1) */
    const double *rec_s;   /* their scores */
    int64_t *span_rec;     /* n * max_words + 1: each span's first record */
    PyObject *step_cb, *rules_cb, *root_cb;
    Cand *nodes;
    size_t n_nodes, cap_nodes;
    int32_t *ibuf;
    size_t n_ibuf, cap_ibuf;
    Span *spans;           /* (n+1)^2 */
    /* the tops of the span being built */
    int32_t *top_cat, *top_len;
    Cand *top_pool;        /* T * (beam + 1) */
    int T, cap_T;
} Parse;

static int push_node(Parse *p, const Cand *c) {
    if (p->n_nodes == p->cap_nodes) {
        size_t cap = p->cap_nodes ? 2 * p->cap_nodes : 1024;
        Cand *got = realloc(p->nodes, cap * sizeof(Cand));
        if (!got) return -1;
        p->nodes = got;
        p->cap_nodes = cap;
    }
    p->nodes[p->n_nodes++] = *c;
    return 0;
}

static int reserve_ibuf(Parse *p, size_t more) {
    if (p->n_ibuf + more > p->cap_ibuf) {
        size_t cap = p->cap_ibuf ? p->cap_ibuf : 4096;
        while (cap < p->n_ibuf + more) cap *= 2;
        int32_t *got = realloc(p->ibuf, cap * sizeof(int32_t));
        if (!got) return -1;
        p->ibuf = got;
        p->cap_ibuf = cap;
    }
    return 0;
}

/* (-x.s, x.slot) < (-y.s, y.slot), as Python compares the candidate tuples */
static inline int cand_less(const Cand *x, const Cand *y) {
    double nx = -x->s, ny = -y->s;
    return nx < ny || (!(ny < nx) && x->slot < y->slot);
}

static int top_of(Parse *p, int32_t cat) {
    for (int t = 0; t < p->T; t++)
        if (p->top_cat[t] == cat) return t;
    if (p->T == p->cap_T) {
        int cap = p->cap_T ? 2 * p->cap_T : 16;
        int32_t *tc = realloc(p->top_cat, cap * sizeof(int32_t));
        if (!tc) return -1;
        p->top_cat = tc;
        int32_t *tl = realloc(p->top_len, cap * sizeof(int32_t));
        if (!tl) return -1;
        p->top_len = tl;
        Cand *pool = realloc(p->top_pool, (size_t)cap * (p->beam + 1) * sizeof(Cand));
        if (!pool) return -1;
        p->top_pool = pool;
        p->cap_T = cap;
    }
    p->top_cat[p->T] = cat;
    p->top_len[p->T] = 0;
    return p->T++;
}

/* bisect.insort (candidates never compare equal: slots differ), then drop the last if `pop` */
static void insort(Parse *p, int t, const Cand *c, int pop) {
    Cand *top = p->top_pool + (size_t)t * (p->beam + 1);
    int len = p->top_len[t], pos = len;
    while (pos > 0 && cand_less(c, &top[pos - 1])) pos--;
    memmove(&top[pos + 1], &top[pos], (size_t)(len - pos) * sizeof(Cand));
    top[pos] = *c;
    p->top_len[t] = pop ? len : len + 1;
}

static inline Cand *last_of(Parse *p, int t) {
    return p->top_pool + (size_t)t * (p->beam + 1) + p->top_len[t] - 1;
}

/* the lexical, skip>, binary offers of the Python path's lexical branch: insert if room,
 * else only a strictly better score enters (its slot is the largest so far) */
static int offer(Parse *p, const Cand *c) {
    int t = top_of(p, c->cat);
    if (t < 0) return -1;
    if (p->top_len[t] < p->beam)
        insort(p, t, c, 0);
    else if (-c->s < -last_of(p, t)->s)
        insort(p, t, c, 1);
    return 0;
}

static int get_rules(Parse *p, int32_t lc, int32_t rc, int64_t *out) {
    uint64_t key = ((uint64_t)(uint32_t)lc << 32) | (uint32_t)rc;
    int64_t *got = map_find(&p->core->rules, key);
    if (got) {
        *out = *got;
        return 0;
    }
    PyObject *res = PyObject_CallFunction(p->rules_cb, "ii", lc, rc);
    if (!res) return -1;
    PyObject *seq = PySequence_Fast(res, "rules must return a sequence");
    Py_DECREF(res);
    if (!seq) return -1;
    Py_ssize_t count = PySequence_Fast_GET_SIZE(seq);
    Core *core = p->core;
    if (count > 255) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_ValueError, "more than 255 combinators for one pair of categories");
        return -1;
    }
    if (core->n_rules + count > core->cap_rules) {
        size_t cap = core->cap_rules ? 2 * core->cap_rules : 256;
        while (cap < core->n_rules + count) cap *= 2;
        Rule *rl = realloc(core->rule_list, cap * sizeof(Rule));
        if (!rl) {
            Py_DECREF(seq);
            PyErr_NoMemory();
            return -1;
        }
        core->rule_list = rl;
        core->cap_rules = cap;
    }
    size_t start = core->n_rules;
    for (Py_ssize_t k = 0; k < count; k++) {
        Rule r;
        if (!PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, k), "iiii", &r.rule, &r.cat, &r.op, &r.left_fn)) {
            Py_DECREF(seq);
            return -1;
        }
        core->rule_list[start + k] = r;
    }
    Py_DECREF(seq);
    core->n_rules += count;
    *out = ((int64_t)start << 8) | count;
    if (map_put(&core->rules, key, *out) < 0) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

/* the form of one combinator step (-1: none), or -2 on a Python error */
static int32_t get_step(Parse *p, int32_t op, int32_t f, int32_t x) {
    uint64_t key = ((uint64_t)op << 62) | ((uint64_t)(uint32_t)f << 31) | (uint32_t)x;
    int64_t *got = map_find(&p->core->steps, key);
    if (got) return (int32_t)*got;
    long v = terms_step(&p->core->terms, op, f, x);
    if (v == T_ERROR) return -2;
    if (v == T_FALLBACK) {  /* what the C forms do not write: Python's apply_lf / compose_lf */
        PyObject *res = PyObject_CallFunction(p->step_cb, "iii", op, f, x);
        if (!res) return -2;
        v = PyLong_AsLong(res);
        Py_DECREF(res);
        if (v == -1 && PyErr_Occurred()) return -2;
    }
    if (map_put(&p->core->steps, key, v) < 0) {
        PyErr_NoMemory();
        return -2;
    }
    return (int32_t)v;
}

static inline Span *span_at(Parse *p, int i, int j) { return &p->spans[i * (p->n + 1) + j]; }

/* group g of a span: (category, offset of its nodes in ibuf, count) */
static inline const int32_t *group_of(Parse *p, const Span *sp, int g) { return p->ibuf + sp->groups + 3 * g; }

static inline int32_t skip_ref(Parse *p, int i, int j) { return -(1 + i * (p->n + 1) + j); }

/* a lexical record: span index, category id, form id, constants mask, features offset, count */
#define REC 6

/* the lexical items of span i..j as candidates (offered to the span's tops, or, for the
 * whole sentence, appended to the node table) */
static int lexical(Parse *p, int i, int j, int64_t *slot, int root) {
    int64_t sp = (int64_t)i * p->max_words + (j - i - 1);
    for (int64_t q = p->span_rec[sp]; q < p->span_rec[sp + 1]; q++) {
        const int64_t *r = p->recs + REC * q;
        Cand c;
        c.cat = (int32_t)r[1];
        c.lf = (int32_t)r[2];
        c.mask = (uint64_t)r[3];
        c.s = p->rec_s[q];
        c.leaf = (int32_t)q;
        c.slot = (*slot)++;
        c.rule = R_LEX;
        c.a = c.b = -1;
        c.shared = 0;
        c.start = i;
        c.end = j;
        c.pad = 0;
        if (root) {
            if (push_node(p, &c) < 0) return -1;
        } else if (offer(p, &c) < 0)
            return -1;
    }
    return 0;
}

/* span i..j, not the whole sentence: gal_ppl.ccg.chart_fast._span */
static int build_span(Parse *p, int i, int j) {
    int64_t slot = 0;
    p->T = 0;
    int beam = p->beam;
    if (j - i <= p->max_words && lexical(p, i, j, &slot, 0) < 0) return -1;
    if (j - i > 1) {
        double sa = p->skip[i];
        Span *below = span_at(p, i + 1, j);
        if (below->present) {
            for (int q = 0; q < below->ncell; q++) {
                int32_t bi = p->ibuf[below->cell + q];
                const Cand *b = &p->nodes[bi];
                Cand c = {.s = sa + b->s, .slot = slot++, .rule = R_SKIPR, .cat = b->cat, .lf = b->lf,
                          .a = skip_ref(p, i, i + 1), .b = bi, .leaf = -1, .shared = 0, .start = i, .end = j,
                          .pad = 0, .mask = b->mask};
                if (offer(p, &c) < 0) return -1;
            }
        }
        double dup = p->dup, dpos = p->dpos;
        for (int k = i + 1; k < j; k++) {
            Span *left = span_at(p, i, k), *right = span_at(p, k, j);
            if (!left->present || !right->present) continue;
            for (int lg = 0; lg < left->ngroups; lg++) {
                const int32_t *L = group_of(p, left, lg);
                int32_t lc = L[0], loff = L[1], nl = L[2];
                for (int rg = 0; rg < right->ngroups; rg++) {
                    const int32_t *R = group_of(p, right, rg);
                    int32_t rc = R[0], roff = R[1], nr = R[2];
                    int64_t rr;
                    if (get_rules(p, lc, rc, &rr) < 0) return -1;
                    int nrules = (int)(rr & 0xff);
                    if (!nrules) continue;
                    double r0 = p->nodes[p->ibuf[roff]].s;
                    for (int q = 0; q < nrules; q++) {
                        Rule rule = p->core->rule_list[(rr >> 8) + q];
                        int64_t base = slot;
                        slot += (int64_t)nl * nr;
                        int t = top_of(p, rule.cat);
                        if (t < 0) return -1;
                        for (int ia = 0; ia < nl; ia++) {
                            int32_t ai = p->ibuf[loff + ia];
                            const Cand *a = &p->nodes[ai];
                            double sa2 = a->s;
                            if (p->top_len[t] >= beam && -(sa2 + r0 + dpos) >= -last_of(p, t)->s) break;
                            for (int ib = 0; ib < nr; ib++) {
                                int32_t bi = p->ibuf[roff + ib];
                                const Cand *b = &p->nodes[bi];
                                double s = sa2 + b->s;
                                int full = p->top_len[t] >= beam;
                                if (full && -(s + dpos) >= -last_of(p, t)->s) break;
                                int shared = (a->mask & b->mask) != 0;
                                if (shared) {
                                    if (!p->allow_dup) continue;
                                    s = s + dup;
                                    if (full && -s >= -last_of(p, t)->s) continue;
                                }
                                int32_t lf = rule.left_fn ? get_step(p, rule.op, a->lf, b->lf)
                                                          : get_step(p, rule.op, b->lf, a->lf);
                                if (lf == -2) return -1;
                                if (lf < 0) continue;
                                a = &p->nodes[ai];  /* (the node table is not grown here, but stay safe) */
                                b = &p->nodes[bi];
                                Cand c = {.s = s, .slot = base + (int64_t)ia * nr + ib, .rule = rule.rule,
                                          .cat = rule.cat, .lf = lf, .a = ai, .b = bi, .leaf = -1,
                                          .shared = shared, .start = i, .end = j, .pad = 0,
                                          .mask = a->mask | b->mask};
                                insort(p, t, &c, full);
                            }
                        }
                    }
                }
            }
        }
    }
    /* the groups: nonempty tops sorted by their best candidate; then the cell, best first */
    int order[p->T > 0 ? p->T : 1];
    int ng = 0;
    for (int t = 0; t < p->T; t++)
        if (p->top_len[t] > 0) order[ng++] = t;
    if (!ng) return 0;
    for (int g = 1; g < ng; g++) {  /* insertion sort by the best candidate (a few dozen groups) */
        int x = order[g], pos = g;
        while (pos > 0 && cand_less(p->top_pool + (size_t)x * (beam + 1),
                                    p->top_pool + (size_t)order[pos - 1] * (beam + 1))) {
            order[pos] = order[pos - 1];
            pos--;
        }
        order[pos] = x;
    }
    int total = 0;
    for (int g = 0; g < ng; g++) total += p->top_len[order[g]];
    if (reserve_ibuf(p, (size_t)total * 2 + 3 * ng) < 0) return -1;
    Span *sp = span_at(p, i, j);
    sp->present = 1;
    sp->ngroups = ng;
    sp->groups = (int32_t)p->n_ibuf;
    p->n_ibuf += 3 * ng;
    int32_t nodes_off = (int32_t)p->n_ibuf;
    p->n_ibuf += total;
    int32_t w = nodes_off;
    for (int g = 0; g < ng; g++) {
        int t = order[g];
        Cand *top = p->top_pool + (size_t)t * (beam + 1);
        p->ibuf[sp->groups + 3 * g] = p->top_cat[t];
        p->ibuf[sp->groups + 3 * g + 1] = w;
        p->ibuf[sp->groups + 3 * g + 2] = p->top_len[t];
        for (int q = 0; q < p->top_len[t]; q++) {
            p->ibuf[w++] = (int32_t)p->n_nodes;
            if (push_node(p, &top[q]) < 0) return -1;
        }
    }
    sp->cell = (int32_t)p->n_ibuf;
    sp->ncell = total;
    p->n_ibuf += total;
    /* merge: insertion sort of the groups' nodes by (-s, slot) (a few dozen at most) */
    int32_t *cell = p->ibuf + sp->cell;
    for (int q = 0; q < total; q++) {
        int32_t x = p->ibuf[nodes_off + q];
        int pos = q;
        while (pos > 0 && cand_less(&p->nodes[x], &p->nodes[cell[pos - 1]])) {
            cell[pos] = cell[pos - 1];
            pos--;
        }
        cell[pos] = x;
    }
    return 0;
}

typedef struct {
    double negt, neg;
    int64_t slot;
    int32_t node;
    double t;
} Row;

static int cmp_rows(const void *x, const void *y) {
    const Row *a = x, *b = y;
    if (a->negt < b->negt) return -1;
    if (b->negt < a->negt) return 1;
    if (a->neg < b->neg) return -1;
    if (b->neg < a->neg) return 1;
    return (a->slot > b->slot) - (a->slot < b->slot);
}

/* the whole sentence's candidates (never pruned), appended to the node table in creation
 * order: gal_ppl.ccg.chart_fast._root_candidates */
static int root_candidates(Parse *p) {
    int n = p->n;
    int64_t slot = 0;
    if (n <= p->max_words && lexical(p, 0, n, &slot, 1) < 0) return -1;
    if (n <= 1) return 0;
    double *run = malloc((size_t)(n + 1) * sizeof(double));  /* the skip runs k..n */
    if (!run) return -1;
    run[n - 1] = p->skip[n - 1];
    for (int k = n - 2; k >= 0; k--) run[k] = p->skip[k] + run[k + 1];
    int rc_ = -1;
    double sa = p->skip[0];
    Span *below = span_at(p, 1, n);
    if (below->present) {
        for (int q = 0; q < below->ncell; q++) {
            int32_t bi = p->ibuf[below->cell + q];
            Cand b = p->nodes[bi];
            Cand c = {.s = sa + b.s, .slot = slot++, .rule = R_SKIPR, .cat = b.cat, .lf = b.lf,
                      .a = skip_ref(p, 0, 1), .b = bi, .leaf = -1, .shared = 0, .start = 0, .end = n, .pad = 0,
                      .mask = b.mask};
            if (push_node(p, &c) < 0) goto done;
        }
    }
    for (int k = 1; k < n; k++) {
        Span *left = span_at(p, 0, k), *right = span_at(p, k, n);
        if (!left->present || !right->present) continue;
        for (int lg = 0; lg < left->ngroups; lg++) {
            const int32_t *L = group_of(p, left, lg);
            for (int rg = 0; rg < right->ngroups; rg++) {
                const int32_t *R = group_of(p, right, rg);
                int32_t loff = L[1], nl = L[2], roff = R[1], nr = R[2];
                int64_t rr;
                if (get_rules(p, L[0], R[0], &rr) < 0) goto done;
                int nrules = (int)(rr & 0xff);
                for (int q = 0; q < nrules; q++) {
                    Rule rule = p->core->rule_list[(rr >> 8) + q];
                    for (int ia = 0; ia < nl; ia++) {
                        int32_t ai = p->ibuf[loff + ia];
                        for (int ib = 0; ib < nr; ib++) {
                            int32_t bi = p->ibuf[roff + ib];
                            Cand a = p->nodes[ai], b = p->nodes[bi];
                            int shared = (a.mask & b.mask) != 0;
                            if (shared && !p->allow_dup) continue;
                            int32_t lf = rule.left_fn ? get_step(p, rule.op, a.lf, b.lf)
                                                      : get_step(p, rule.op, b.lf, a.lf);
                            if (lf == -2) goto done;
                            if (lf < 0) continue;
                            double s = a.s + b.s;
                            if (shared) s = s + p->dup;
                            Cand c = {.s = s, .slot = slot++, .rule = rule.rule, .cat = rule.cat, .lf = lf,
                                      .a = ai, .b = bi, .leaf = -1, .shared = shared, .start = 0, .end = n,
                                      .pad = 0, .mask = a.mask | b.mask};
                            if (push_node(p, &c) < 0) goto done;
                        }
                    }
                }
            }
        }
    }
    for (int k = 1; k < n; k++) {
        double ss = run[k];
        Span *left = span_at(p, 0, k);
        if (!left->present) continue;
        for (int q = 0; q < left->ncell; q++) {
            int32_t ai = p->ibuf[left->cell + q];
            Cand a = p->nodes[ai];
            Cand c = {.s = a.s + ss, .slot = slot++, .rule = R_LSKIP, .cat = a.cat, .lf = a.lf, .a = ai,
                      .b = skip_ref(p, k, n), .leaf = -1, .shared = 0, .start = 0, .end = n, .pad = 0,
                      .mask = a.mask};
            if (push_node(p, &c) < 0) goto done;
        }
    }
    rc_ = 0;
done:
    free(run);
    if (rc_ < 0 && !PyErr_Occurred()) PyErr_NoMemory();
    return rc_;
}

/* ------------------------------------------------------------------ a parse's chart */
typedef struct {
    PyObject_HEAD
    Cand *nodes;
    size_t n_nodes;
    int64_t *feats;        /* the leaves' features, flat */
    int64_t *rec_feat;     /* per lexical record: offset, count into feats */
    int64_t *skip_feat;    /* per word: offset, count */
    int64_t dup_feat;
    int n;
    int64_t *root_feat;    /* per node of the whole sentence's candidates: offset, count into rfeats (-1: none) */
    int64_t *rfeats;
    size_t first;          /* the first node of the whole sentence's candidates */
    double *skip;          /* the words' skip scores */
} ChartResult;

static void ChartResult_dealloc(ChartResult *self) {
    free(self->nodes);
    free(self->feats);
    free(self->rec_feat);
    free(self->skip_feat);
    free(self->root_feat);
    free(self->rfeats);
    free(self->skip);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *ChartResult_node(ChartResult *self, PyObject *arg) {
    Py_ssize_t k = PyLong_AsSsize_t(arg);
    if (k == -1 && PyErr_Occurred()) return NULL;
    if (k < 0 || (size_t)k >= self->n_nodes) {
        PyErr_SetString(PyExc_IndexError, "no such node");
        return NULL;
    }
    const Cand *c = &self->nodes[k];
    return Py_BuildValue("(dLiiiiiiiii)", c->s, (long long)c->slot, c->rule, c->cat, c->lf, c->a, c->b, c->leaf,
                         c->shared, c->start, c->end);
}

static int skip_feats(ChartResult *self, int i, int j, IntVec *out) {
    for (int k = i; k < j; k++)
        if (iv_push(out, self->feats + self->skip_feat[2 * k], self->skip_feat[2 * k + 1]) < 0) return -1;
    return 0;
}

/* chart_fast._feats: the left part's, the right part's, then dup_constant's when shared */
static int node_feats(ChartResult *self, int32_t k, IntVec *out) {
    if (k < 0) {  /* the skip run i..j */
        int code = -1 - k;
        return skip_feats(self, code / (self->n + 1), code % (self->n + 1), out);
    }
    const Cand *c = &self->nodes[k];
    if (c->rule == R_LEX)
        return iv_push(out, self->feats + self->rec_feat[2 * c->leaf], self->rec_feat[2 * c->leaf + 1]);
    if (node_feats(self, c->a, out) < 0 || node_feats(self, c->b, out) < 0) return -1;
    if (c->shared) return iv_push(out, &self->dup_feat, 1);
    return 0;
}

/* root candidate k's features, its root features last; -1 (an error set) when k is not a
 * root of type <e,t> or memory runs out */
static int root_row_feats(ChartResult *self, Py_ssize_t k, IntVec *out) {
    if (k < (Py_ssize_t)self->first || (size_t)k >= self->n_nodes || self->root_feat[2 * (k - self->first)] < 0) {
        PyErr_SetString(PyExc_IndexError, "not a root of type <e,t>");
        return -1;
    }
    const int64_t *rf = self->root_feat + 2 * (k - self->first);
    if (node_feats(self, (int32_t)k, out) < 0 || iv_push(out, self->rfeats + rf[0], rf[1]) < 0) {
        PyErr_NoMemory();
        return -1;
    }
    return 0;
}

/* features(k): the feature tuple of the whole sentence's candidate k with its root features */
static PyObject *ChartResult_features(ChartResult *self, PyObject *arg) {
    Py_ssize_t k = PyLong_AsSsize_t(arg);
    if (k == -1 && PyErr_Occurred()) return NULL;
    IntVec out = {0};
    if (root_row_feats(self, k, &out) < 0) {
        free(out.v);
        return NULL;
    }
    PyObject *t = PyTuple_New((Py_ssize_t)out.len);
    if (t) {
        for (size_t q = 0; q < out.len; q++) {
            PyObject *x = PyLong_FromLongLong(out.v[q]);
            if (!x) {
                Py_DECREF(t);
                t = NULL;
                break;
            }
            PyTuple_SET_ITEM(t, (Py_ssize_t)q, x);
        }
    }
    free(out.v);
    return t;
}

static PyObject *ChartResult_skips(ChartResult *self, PyObject *Py_UNUSED(ignored)) {
    PyObject *out = PyList_New(self->n);
    if (!out) return NULL;
    for (int k = 0; k < self->n; k++) {
        PyObject *x = PyFloat_FromDouble(self->skip[k]);
        if (!x) {
            Py_DECREF(out);
            return NULL;
        }
        PyList_SET_ITEM(out, k, x);
    }
    return out;
}

static PyMethodDef ChartResult_methods[] = {
    {"skips", (PyCFunction)ChartResult_skips, METH_NOARGS, "skips() -> the words' skip scores"},
    {"node", (PyCFunction)ChartResult_node, METH_O,
     "node(k) -> (score, slot, rule, cat, form, a, b, leaf, shared, start, end)"},
    {"features", (PyCFunction)ChartResult_features, METH_O,
     "features(k) -> the feature indices of root candidate k, its root features last"},
    {NULL, NULL, 0, NULL}};

static PyTypeObject ChartResultType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "gal_ppl.ccg._chart_core.ChartResult",
    .tp_basicsize = sizeof(ChartResult),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The node table of one compiled parse (see chart_core._Decoder).",
    .tp_dealloc = (destructor)ChartResult_dealloc,
    .tp_methods = ChartResult_methods,
};

static int get_buffer(PyObject *o, Py_buffer *view, const char *fmt, size_t item, const char *name) {
    if (PyObject_GetBuffer(o, view, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) return -1;
    if ((size_t)view->itemsize != item || !view->format || strcmp(view->format, fmt) != 0) {
        PyErr_Format(PyExc_TypeError, "chart core: %s must be a contiguous buffer of '%s'", name, fmt);
        PyBuffer_Release(view);
        return -1;
    }
    return 0;
}

/* one root form's (score, features offset, count) in a parse's table of them */
static int push_root(double **vals, size_t *n, size_t *cap, double v, size_t off, int64_t m) {
    if (*n == *cap) {
        size_t c = *cap ? 2 * *cap : 32;
        double *got = realloc(*vals, c * 3 * sizeof(double));
        if (!got) return -1;
        *vals = got;
        *cap = c;
    }
    (*vals)[3 * *n] = v;
    (*vals)[3 * *n + 1] = (double)off;
    (*vals)[3 * *n + 2] = (double)m;
    (*n)++;
    return 0;
}

/* a sum of weights in Python's left-to-right order, from the first term */
static double wsum(const double *w, Py_ssize_t nw, const int64_t *f, int64_t count, int *bad) {
    double s = 0.0;
    for (int64_t q = 0; q < count; q++) {
        if (f[q] < 0 || f[q] >= nw) {
            *bad = 1;
            return 0.0;
        }
        s = q ? s + w[f[q]] : w[f[q]];
    }
    return s;
}

/* ------------------------------------------------------------------ the cut to the best forms */
typedef struct {
    double key;   /* minus the form's log-sum */
    int64_t g;    /* the form's position of first appearance */
} FormKey;

static int cmp_forms(const void *x, const void *y) {
    const FormKey *a = x, *b = y;
    if (a->key < b->key) return -1;
    if (b->key < a->key) return 1;
    return (a->g > b->g) - (a->g < b->g);
}

/* The cut to the `forms` best forms in ParseResult's order (chart_core.parse_compiled): the
 * forms in order of first appearance among the sorted rows; a form's log-sum of its rows'
 * totals as chart_items.float_logsumexp computes it (the max, then 0.0 + exp(t - max) added in
 * row order, then max + log(sum)); the forms sorted by it, best first, stably; the first
 * `forms` kept, each with its rows in row order. *sig gets the int64s [G, K, F, the kept
 * forms' ids (G), their row counts (G), each kept row's feature count (K), the features (F)],
 * which are what the ParseResult is made of (the same bytes: the same result); *kept the K
 * rows' node indices (int64) then their totals (double). */
static int cut_forms(ChartResult *chart, const Cand *nodes, const Row *rows, size_t nrows, int forms,
                     PyObject **sig, PyObject **kept) {
    int rc_ = -1;
    Map gm = {0};
    int64_t *grp = malloc((nrows ? nrows : 1) * sizeof(int64_t));
    int64_t *gform = malloc((nrows ? nrows : 1) * sizeof(int64_t)), *count = NULL, *rank = NULL, *pos = NULL;
    double *gmax = malloc((nrows ? nrows : 1) * sizeof(double)), *gsum = NULL;
    FormKey *order = NULL;
    IntVec head = {0}, feats = {0}, lens = {0};
    size_t ng = 0;
    if (!grp || !gform || !gmax || map_init(&gm, 64) < 0) goto done;
    for (size_t q = 0; q < nrows; q++) {
        uint64_t key = (uint64_t)(uint32_t)nodes[rows[q].node].lf;
        int64_t *got = map_find(&gm, key);
        int64_t g;
        if (got) {
            g = *got;
            if (rows[q].t > gmax[g]) gmax[g] = rows[q].t;
        } else {
            g = (int64_t)ng++;
            if (map_put(&gm, key, g) < 0) goto done;
            gform[g] = (int64_t)key;
            gmax[g] = rows[q].t;
        }
        grp[q] = g;
    }
    gsum = calloc(ng ? ng : 1, sizeof(double));
    count = calloc(ng ? ng : 1, sizeof(int64_t));
    rank = malloc((ng ? ng : 1) * sizeof(int64_t));
    pos = malloc((ng ? ng : 1) * sizeof(int64_t));
    order = malloc((ng ? ng : 1) * sizeof(FormKey));
    if (!gsum || !count || !rank || !pos || !order) goto done;
    for (size_t q = 0; q < nrows; q++) {
        gsum[grp[q]] += exp(rows[q].t - gmax[grp[q]]);
        count[grp[q]]++;
    }
    for (size_t g = 0; g < ng; g++) order[g] = (FormKey){.key = -(gmax[g] + log(gsum[g])), .g = (int64_t)g};
    qsort(order, ng, sizeof(FormKey), cmp_forms);
    size_t keep = ng < (size_t)forms ? ng : (size_t)forms, k = 0;
    for (size_t g = 0; g < ng; g++) rank[g] = -1;
    int64_t hdr[3] = {(int64_t)keep, 0, 0};
    if (iv_push(&head, hdr, 3) < 0) goto done;
    for (size_t r = 0; r < keep; r++) {
        rank[order[r].g] = (int64_t)r;
        pos[r] = (int64_t)k;
        k += (size_t)count[order[r].g];
        if (iv_push(&head, &gform[order[r].g], 1) < 0) goto done;
    }
    for (size_t r = 0; r < keep; r++)
        if (iv_push(&head, &count[order[r].g], 1) < 0) goto done;
    int64_t *slot_of = malloc((k ? k : 1) * sizeof(int64_t));  /* output position -> row */
    if (!slot_of) goto done;
    for (size_t q = 0; q < nrows; q++)
        if (rank[grp[q]] >= 0) slot_of[pos[rank[grp[q]]]++] = (int64_t)q;
    *kept = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)(k * 16));
    if (!*kept) {
        free(slot_of);
        goto done;
    }
    int64_t *kidx = (int64_t *)PyBytes_AS_STRING(*kept);
    double *ktot = (double *)(kidx + k);
    for (size_t r = 0; r < k; r++) {
        const Row *row = &rows[slot_of[r]];
        size_t before = feats.len;
        kidx[r] = row->node;
        ktot[r] = row->t;
        if (root_row_feats(chart, row->node, &feats) < 0) {
            free(slot_of);
            goto done;
        }
        int64_t m = (int64_t)(feats.len - before);
        if (iv_push(&lens, &m, 1) < 0) {
            free(slot_of);
            goto done;
        }
    }
    free(slot_of);
    head.v[1] = (int64_t)k;
    head.v[2] = (int64_t)feats.len;
    *sig = PyBytes_FromStringAndSize(NULL, (Py_ssize_t)((head.len + lens.len + feats.len) * 8));
    if (!*sig) goto done;
    char *out = PyBytes_AS_STRING(*sig);
    memcpy(out, head.v, head.len * 8);
    if (lens.len) memcpy(out + head.len * 8, lens.v, lens.len * 8);
    if (feats.len) memcpy(out + (head.len + lens.len) * 8, feats.v, feats.len * 8);
    rc_ = 0;
done:
    if (rc_ < 0 && !PyErr_Occurred()) PyErr_NoMemory();
    map_free(&gm);
    free(grp);
    free(gform);
    free(gmax);
    free(gsum);
    free(count);
    free(rank);
    free(pos);
    free(order);
    free(head.v);
    free(feats.v);
    free(lens.v);
    return rc_;
}

/* Core.parse(n, beam, max_words, allow_dup, weights, recs, rec_scores, feats, skip_feat,
 *            skip_scores, dup_score, dup_feat, step, rules, root)
 * -> (form ids, totals, node indices, ChartResult): the whole sentence's candidates of type
 * <e,t> sorted as _scored_roots sorts them. With `weights` (a float64 buffer) every score is
 * the sum of its features' weights (lexical items, skips and dup_constant from the first
 * term, as Parser sums them; a root form's from 0); with None, rec_scores, skip_scores and
 * dup_score give them, and root(form id) returns (score, features) or None. */
static PyObject *Core_parse(Core *self, PyObject *args) {
    Parse P;
    memset(&P, 0, sizeof P);
    PyObject *weights, *recs_o, *rec_s_o, *feats_o, *skipf_o, *skip_s_o;
    long long dup_feat, root_gen;
    int forms = 0;
    if (!PyArg_ParseTuple(args, "iiipOOOOOOdLOOOL|i", &P.n, &P.beam, &P.max_words, &P.allow_dup, &weights, &recs_o,
                          &rec_s_o, &feats_o, &skipf_o, &skip_s_o, &P.dup, &dup_feat, &P.step_cb, &P.rules_cb,
                          &P.root_cb, &root_gen, &forms))
        return NULL;
    int n = P.n;
    if (n < 1 || P.beam < 1 || P.max_words < 1) {
        PyErr_SetString(PyExc_ValueError, "chart core: n, beam and max_words must be positive");
        return NULL;
    }
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "chart core: already parsing (re-entered)");
        return NULL;
    }
    Py_buffer wv = {0}, rv = {0}, rsv = {0}, fv = {0}, sfv = {0}, ssv = {0};
    int have_w = weights != Py_None;
    int global_roots = have_w && root_gen >= 0;  /* root features memoised across parses */
    if (global_roots && root_gen != self->root_gen) {
        map_free(&self->roots);
        if (map_init(&self->roots, 1024) < 0) return PyErr_NoMemory();
        self->root_store.len = 0;
        self->root_gen = root_gen;
    }
    if (have_w && get_buffer(weights, &wv, "d", 8, "weights") < 0) return NULL;
    PyObject *result = NULL, *fids = NULL, *totals = NULL, *idx = NULL, *sig = NULL, *kept = NULL;
    ChartResult *chart = NULL;
    Row *rows = NULL;
    Map rootmemo = {0};
    double *rootval = NULL, *rec_s = NULL;
    IntVec rfeats = {0};
    size_t n_rootval = 0, cap_rootval = 0;
    self->busy = 1;
    if (get_buffer(recs_o, &rv, "q", 8, "recs") < 0 || get_buffer(feats_o, &fv, "q", 8, "feats") < 0
            || get_buffer(skipf_o, &sfv, "q", 8, "skip_feat") < 0) goto out;
    if (!have_w && (get_buffer(rec_s_o, &rsv, "d", 8, "rec_scores") < 0
                    || get_buffer(skip_s_o, &ssv, "d", 8, "skip_scores") < 0)) goto out;
    Py_ssize_t nrec = rv.len / (REC * 8), nfeat = fv.len / 8, nw = have_w ? wv.len / 8 : 0;
    const int64_t *recs = rv.buf, *feats = fv.buf, *skipf = sfv.buf;
    if (rv.len % (REC * 8) || sfv.len != 16 * n || (!have_w && (rsv.len != 8 * nrec || ssv.len != 8 * n))) {
        PyErr_SetString(PyExc_ValueError, "chart core: inconsistent lengths");
        goto out;
    }
    for (Py_ssize_t q = 0; q < nrec; q++) {
        const int64_t *r = recs + REC * q;
        if (r[0] < 0 || r[0] >= (int64_t)n * P.max_words || (q && r[0] < recs[REC * (q - 1)]) || r[4] < 0
                || r[5] < 0 || r[4] + r[5] > nfeat) {
            PyErr_SetString(PyExc_ValueError, "chart core: bad lexical record");
            goto out;
        }
    }
    for (int k = 0; k < n; k++)
        if (skipf[2 * k] < 0 || skipf[2 * k + 1] < 1 || skipf[2 * k] + skipf[2 * k + 1] > nfeat) {
            PyErr_SetString(PyExc_ValueError, "chart core: bad skip features");
            goto out;
        }
    P.core = self;
    P.recs = recs;
    P.skip = malloc((size_t)n * sizeof(double));
    P.spans = calloc((size_t)(n + 1) * (n + 1), sizeof(Span));
    P.span_rec = malloc(((size_t)n * P.max_words + 1) * sizeof(int64_t));
    rec_s = malloc((size_t)(nrec ? nrec : 1) * sizeof(double));
    chart = PyObject_New(ChartResult, &ChartResultType);
    if (chart) {
        chart->nodes = NULL;
        chart->feats = chart->rec_feat = chart->skip_feat = chart->root_feat = chart->rfeats = NULL;
        chart->skip = NULL;
        chart->n_nodes = chart->first = 0;
        chart->n = n;
        chart->dup_feat = dup_feat;
        chart->feats = malloc((size_t)(nfeat ? nfeat : 1) * 8);
        chart->rec_feat = malloc((size_t)(nrec ? 2 * nrec : 1) * 8);
        chart->skip_feat = malloc((size_t)2 * n * 8);
    }
    if (!P.skip || !P.spans || !P.span_rec || !rec_s || !chart || !chart->feats || !chart->rec_feat
            || !chart->skip_feat || map_init(&rootmemo, 256) < 0) {
        if (!PyErr_Occurred()) PyErr_NoMemory();
        goto out;
    }
    memcpy(chart->feats, feats, (size_t)nfeat * 8);
    memcpy(chart->skip_feat, skipf, (size_t)2 * n * 8);
    for (Py_ssize_t q = 0; q < nrec; q++) {
        chart->rec_feat[2 * q] = recs[REC * q + 4];
        chart->rec_feat[2 * q + 1] = recs[REC * q + 5];
    }
    {
        int bad = 0;
        const double *w = wv.buf;
        for (Py_ssize_t q = 0; q < nrec; q++)
            rec_s[q] = have_w ? wsum(w, nw, feats + recs[REC * q + 4], recs[REC * q + 5], &bad)
                              : ((const double *)rsv.buf)[q];
        for (int k = 0; k < n; k++)
            P.skip[k] = have_w ? wsum(w, nw, feats + skipf[2 * k], skipf[2 * k + 1], &bad) : ((const double *)ssv.buf)[k];
        if (have_w) {
            if (dup_feat < 0 || dup_feat >= nw) bad = 1;
            else P.dup = w[dup_feat];
        }
        if (bad) {
            PyErr_SetString(PyExc_IndexError, "chart core: a feature index outside the weights");
            goto out;
        }
    }
    P.rec_s = rec_s;
    {
        int64_t q = 0, nsp = (int64_t)n * P.max_words;
        for (int64_t sp = 0; sp <= nsp; sp++) {
            while (q < nrec && recs[REC * q] < sp) q++;
            P.span_rec[sp] = q;
        }
    }
    P.dpos = P.dup > 0.0 ? P.dup : 0.0;
    /* the spans by length, as fast_chart visits them */
    for (int length = 1; length < n; length++) {
        for (int i = 0; i + length <= n; i++) {
            int j = i + length;
            if (length > P.max_words && !span_at(&P, i + 1, j)->present) {
                int meet = 0;
                for (int k = i + 1; k < j && !meet; k++)
                    meet = span_at(&P, i, k)->present && span_at(&P, k, j)->present;
                if (!meet) continue;
            }
            if (build_span(&P, i, j) < 0) {
                if (!PyErr_Occurred()) PyErr_NoMemory();
                goto out;
            }
        }
    }
    size_t first = P.n_nodes;
    if (root_candidates(&P) < 0) goto out;
    size_t ncand = P.n_nodes - first, nrows = 0;
    rows = malloc((ncand ? ncand : 1) * sizeof(Row));
    chart->root_feat = malloc((ncand ? 2 * ncand : 1) * 8);
    if (!rows || !chart->root_feat) {
        PyErr_NoMemory();
        goto out;
    }
    for (size_t q = first; q < P.n_nodes; q++) {
        Cand *c = &P.nodes[q];
        int64_t *got = map_find(&rootmemo, (uint64_t)(uint32_t)c->lf);
        int64_t at;
        if (got) {
            at = *got;
        } else if (global_roots && map_find(&self->roots, (uint64_t)(uint32_t)c->lf)) {
            int64_t code = *map_find(&self->roots, (uint64_t)(uint32_t)c->lf);
            at = -1;
            if (code >= 0) {
                int64_t off = code >> 16, m = code & 0xffff;
                size_t roff = rfeats.len;
                double v = 0.0;
                for (int64_t t = 0; t < m; t++) {
                    int64_t f = self->root_store.v[off + t];
                    if (f < 0 || f >= nw) {
                        PyErr_SetString(PyExc_IndexError, "chart core: a root feature outside the weights");
                        goto out;
                    }
                    v += ((const double *)wv.buf)[f];  /* as Python's 0 + w[a] + w[b] ... */
                }
                if (iv_push(&rfeats, self->root_store.v + off, m) < 0 || push_root(&rootval, &n_rootval, &cap_rootval,
                                                                                    v, roff, m) < 0) {
                    PyErr_NoMemory();
                    goto out;
                }
                at = (int64_t)n_rootval - 1;
            }
        } else {
            PyObject *r = PyObject_CallFunction(P.root_cb, "i", c->lf);
            if (!r) goto out;
            at = -1;
            if (r != Py_None) {
                PyObject *sc, *fs;
                if (!PyArg_ParseTuple(r, "OO", &sc, &fs)) {
                    Py_DECREF(r);
                    goto out;
                }
                PyObject *seq = PySequence_Fast(fs, "root features must be a sequence");
                if (!seq) {
                    Py_DECREF(r);
                    goto out;
                }
                Py_ssize_t m = PySequence_Fast_GET_SIZE(seq);
                size_t off = rfeats.len;
                double v = 0.0;
                int err = 0;
                for (Py_ssize_t t = 0; t < m && !err; t++) {
                    int64_t f = PyLong_AsLongLong(PySequence_Fast_GET_ITEM(seq, t));
                    if (f == -1 && PyErr_Occurred()) err = 1;
                    else if (iv_push(&rfeats, &f, 1) < 0) err = 2;
                    else if (have_w && sc == Py_None) {
                        if (f < 0 || f >= nw) err = 3;
                        else v += ((const double *)wv.buf)[f];  /* as Python's 0 + w[a] + w[b] ... */
                    }
                }
                Py_DECREF(seq);
                if (!err && sc != Py_None) {
                    v = PyFloat_AsDouble(sc);
                    if (v == -1.0 && PyErr_Occurred()) err = 1;
                } else if (!err && !have_w) {
                    PyErr_SetString(PyExc_ValueError, "chart core: a root score is needed without weights");
                    err = 1;
                }
                Py_DECREF(r);
                if (err) {
                    if (err == 2) PyErr_NoMemory();
                    if (err == 3) PyErr_SetString(PyExc_IndexError, "chart core: a root feature outside the weights");
                    goto out;
                }
                if (push_root(&rootval, &n_rootval, &cap_rootval, v, off, m) < 0) {
                    PyErr_NoMemory();
                    goto out;
                }
                at = (int64_t)n_rootval - 1;
                if (global_roots && m <= 0xffff) {
                    int64_t goff = (int64_t)self->root_store.len;
                    if (iv_push(&self->root_store, rfeats.v + off, m) < 0
                            || map_put(&self->roots, (uint64_t)(uint32_t)c->lf, (goff << 16) | m) < 0) {
                        PyErr_NoMemory();
                        goto out;
                    }
                }
            } else {
                Py_DECREF(r);
                if (global_roots && map_put(&self->roots, (uint64_t)(uint32_t)c->lf, -1) < 0) {
                    PyErr_NoMemory();
                    goto out;
                }
            }
            if (map_put(&rootmemo, (uint64_t)(uint32_t)c->lf, at) < 0) {
                PyErr_NoMemory();
                goto out;
            }
        }
        chart->root_feat[2 * (q - first)] = -1;
        if (at >= 0) {
            double t = c->s + rootval[3 * at];
            chart->root_feat[2 * (q - first)] = (int64_t)rootval[3 * at + 1];
            chart->root_feat[2 * (q - first) + 1] = (int64_t)rootval[3 * at + 2];
            rows[nrows++] = (Row){.negt = -t, .neg = -c->s, .slot = c->slot, .node = (int32_t)q, .t = t};
        }
    }
    qsort(rows, nrows, sizeof(Row), cmp_rows);
    chart->nodes = P.nodes;
    chart->n_nodes = P.n_nodes;
    chart->first = first;
    P.nodes = NULL;
    chart->rfeats = rfeats.v;
    rfeats.v = NULL;
    chart->skip = P.skip;
    P.skip = NULL;
    if (forms > 0) {  /* the cut and ParseResult's arrays (the rows themselves are not wanted) */
        if (cut_forms(chart, chart->nodes, rows, nrows, forms, &sig, &kept) < 0) goto out;
        result = PyTuple_Pack(3, sig, kept, (PyObject *)chart);
        goto out;
    }
    fids = PyList_New((Py_ssize_t)nrows);
    totals = PyList_New((Py_ssize_t)nrows);
    idx = PyList_New((Py_ssize_t)nrows);
    if (!fids || !totals || !idx) goto out;
    for (size_t q = 0; q < nrows; q++) {
        PyObject *f = PyLong_FromLong(chart->nodes[rows[q].node].lf), *t = PyFloat_FromDouble(rows[q].t),
                 *x = PyLong_FromLong(rows[q].node);
        if (!f || !t || !x) {
            Py_XDECREF(f);
            Py_XDECREF(t);
            Py_XDECREF(x);
            goto out;
        }
        PyList_SET_ITEM(fids, (Py_ssize_t)q, f);
        PyList_SET_ITEM(totals, (Py_ssize_t)q, t);
        PyList_SET_ITEM(idx, (Py_ssize_t)q, x);
    }
    result = PyTuple_Pack(4, fids, totals, idx, (PyObject *)chart);
out:
    Py_XDECREF(sig);
    Py_XDECREF(kept);
    Py_XDECREF(fids);
    Py_XDECREF(totals);
    Py_XDECREF(idx);
    Py_XDECREF(chart);
    if (have_w) PyBuffer_Release(&wv);
    if (rv.obj) PyBuffer_Release(&rv);
    if (rsv.obj) PyBuffer_Release(&rsv);
    if (fv.obj) PyBuffer_Release(&fv);
    if (sfv.obj) PyBuffer_Release(&sfv);
    if (ssv.obj) PyBuffer_Release(&ssv);
    free(rows);
    free(rootval);
    free(rec_s);
    free(rfeats.v);
    map_free(&rootmemo);
    free(P.skip);
    free(P.spans);
    free(P.span_rec);
    free(P.nodes);
    free(P.ibuf);
    free(P.top_cat);
    free(P.top_len);
    free(P.top_pool);
    self->busy = 0;
    return result;
}

static PyObject *Core_clear(Core *self, PyObject *Py_UNUSED(ignored)) {
    if (self->busy) {
        PyErr_SetString(PyExc_RuntimeError, "chart core: clear while parsing");
        return NULL;
    }
    map_free(&self->rules);
    map_free(&self->steps);
    map_free(&self->roots);
    self->n_rules = 0;
    self->root_store.len = 0;
    self->root_gen = -1;
    terms_free(&self->terms);
    if (terms_start(&self->terms) < 0) return NULL;
    if (map_init(&self->rules, 1024) < 0 || map_init(&self->steps, 4096) < 0 || map_init(&self->roots, 1024) < 0)
        return PyErr_NoMemory();
    Py_RETURN_NONE;
}

static PyObject *Core_sizeof_memos(Core *self, PyObject *Py_UNUSED(ignored)) {
    return Py_BuildValue("(nn)", (Py_ssize_t)self->rules.len, (Py_ssize_t)self->steps.len);
}

static int Core_init(Core *self, PyObject *args, PyObject *kwds) {
    if (!PyArg_ParseTuple(args, "")) return -1;
    terms_free(&self->terms);
    if (terms_start(&self->terms) < 0) return -1;
    map_free(&self->rules);
    map_free(&self->steps);
    map_free(&self->roots);
    if (map_init(&self->rules, 1024) < 0 || map_init(&self->steps, 4096) < 0 || map_init(&self->roots, 1024) < 0) {
        PyErr_NoMemory();
        return -1;
    }
    self->n_rules = 0;
    self->busy = 0;
    self->root_gen = -1;
    self->root_store.len = 0;
    return 0;
}

static void Core_dealloc(Core *self) {
    map_free(&self->rules);
    map_free(&self->steps);
    map_free(&self->roots);
    free(self->rule_list);
    free(self->root_store.v);
    terms_free(&self->terms);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *Terms_type(Core *core, PyObject *args) {
    Terms *self = &core->terms;
    PyObject *name;
    long long arg = -1, ret = -1;
    if (!PyArg_ParseTuple(args, "O|LL", &name, &arg, &ret)) return NULL;
    int32_t k;
    if (name != Py_None) {
        if (!PyUnicode_Check(name)) return PyErr_Format(PyExc_TypeError, "terms: a base type's name is a str");
        int32_t nm = terms_name(self, name);
        if (nm < 0) return NULL;
        k = terms_type(self, nm, -1, -1);
    } else {
        if (check_type(self, arg) < 0 || check_type(self, ret) < 0) return NULL;
        k = terms_type(self, -1, (int32_t)arg, (int32_t)ret);
    }
    return k < 0 ? NULL : PyLong_FromLong(k);
}

static PyObject *Terms_term(Core *core, PyObject *args) {
    Terms *self = &core->terms;
    int kind;
    PyObject *a, *ops = NULL;
    long long b = -1;
    if (!PyArg_ParseTuple(args, "iO|LO!", &kind, &a, &b, &PyTuple_Type, &ops)) return NULL;
    if (kind < K_VAR || kind > K_NOT) return PyErr_Format(PyExc_ValueError, "terms: no kind %d", kind);
    int32_t ia = -1, local[16], *av = local, out = T_ERROR;
    Py_ssize_t n = ops ? PyTuple_GET_SIZE(ops) : 0;
    if (kind == K_VAR || kind == K_CONST) {
        if (!PyUnicode_Check(a)) return PyErr_Format(PyExc_TypeError, "terms: a name is a str");
        if (check_type(self, b) < 0 || (ia = terms_name(self, a)) < 0) return NULL;
        n = 0;
    } else if (kind != K_AND && kind != K_OR) {
        long long v = PyLong_AsLongLong(a);
        if ((v == -1 && PyErr_Occurred()) || check_term(self, v) < 0) return NULL;
        ia = (int32_t)v;
        if (kind == K_LAM || kind == K_EXISTS) {
            if (self->t[ia].kind != K_VAR) return PyErr_Format(PyExc_ValueError, "terms: a binder binds a variable");
            if (check_term(self, b) < 0) return NULL;
            n = 0;
        } else if (kind == K_NOT) {
            n = 0;
        } else if (n < 1) {
            return PyErr_Format(PyExc_ValueError, "terms: an application has arguments");
        }
    }
    if (n > 16 && !(av = malloc((size_t)n * sizeof(int32_t)))) return PyErr_NoMemory();
    for (Py_ssize_t k = 0; k < n; k++) {
        long long v = PyLong_AsLongLong(PyTuple_GET_ITEM(ops, k));
        if ((v == -1 && PyErr_Occurred()) || check_term(self, v) < 0) goto done;
        av[k] = (int32_t)v;
    }
    out = mk(self, kind, ia, (kind == K_APP || kind == K_AND || kind == K_OR || kind == K_NOT) ? -1 : (int32_t)b, av,
             (int32_t)n);
done:
    if (av != local) free(av);
    return out < 0 ? NULL : PyLong_FromLong(out);
}

static PyObject *Terms_info(Core *core, PyObject *arg) {
    Terms *self = &core->terms;
    long long k = PyLong_AsLongLong(arg);
    if ((k == -1 && PyErr_Occurred()) || check_term(self, k) < 0) return NULL;
    const Term *x = &self->t[k];
    PyObject *ops = PyTuple_New(x->nargs);
    if (!ops) return NULL;
    for (int32_t q = 0; q < x->nargs; q++) {
        PyObject *v = PyLong_FromLong(self->av[x->args + q]);
        if (!v) {
            Py_DECREF(ops);
            return NULL;
        }
        PyTuple_SET_ITEM(ops, q, v);
    }
    if (x->kind == K_VAR || x->kind == K_CONST)
        return Py_BuildValue("(iOiN)", x->kind, PyList_GET_ITEM(self->names, x->a), x->b, ops);
    return Py_BuildValue("(iiiN)", x->kind, x->a, x->b, ops);
}

static PyObject *Terms_type_info(Core *core, PyObject *arg) {
    Terms *self = &core->terms;
    long long k = PyLong_AsLongLong(arg);
    if ((k == -1 && PyErr_Occurred()) || check_type(self, k) < 0) return NULL;
    const TypeRec *r = &self->ty[k];
    if (r->name >= 0) return Py_BuildValue("(Oii)", PyList_GET_ITEM(self->names, r->name), -1, -1);
    return Py_BuildValue("(Oii)", Py_None, r->arg, r->ret);
}

static PyObject *Terms_type_of(Core *core, PyObject *arg) {
    Terms *self = &core->terms;
    long long k = PyLong_AsLongLong(arg);
    if ((k == -1 && PyErr_Occurred()) || check_term(self, k) < 0) return NULL;
    return PyLong_FromLong(self->t[k].type);
}

static PyObject *Terms_repr(Core *core, PyObject *arg) {
    Terms *self = &core->terms;
    long long k = PyLong_AsLongLong(arg);
    if ((k == -1 && PyErr_Occurred()) || check_term(self, k) < 0 || term_repr(self, (int32_t)k) < 0) return NULL;
    return PyUnicode_DecodeUTF8(self->t[k].repr, self->t[k].rlen, "strict");
}

static PyObject *Terms_step(Core *core, PyObject *args) {
    Terms *self = &core->terms;
    int op;
    long long f, x;
    if (!PyArg_ParseTuple(args, "iLL", &op, &f, &x)) return NULL;
    if (check_term(self, f) < 0 || check_term(self, x) < 0) return NULL;
    int32_t got = terms_step(self, op != 0, (int32_t)f, (int32_t)x);
    return got == T_ERROR ? NULL : PyLong_FromLong(got);
}

static PyObject *Terms_len(Core *core, PyObject *Py_UNUSED(ignored)) { return PyLong_FromSize_t(core->terms.nt); }

static PyMethodDef Core_methods[] = {
    {"parse", (PyCFunction)Core_parse, METH_VARARGS,
     "parse(n, beam, max_words, allow_dup, weights, recs, rec_scores, feats, skip_feat, skip_scores, dup, "
     "dup_feat, step, rules, root, root_gen[, forms]) -> (form ids, totals, node indices, node table), or with "
     "forms > 0 (the arrays of the cut to that many forms, the kept rows, node table)"},
    {"type", (PyCFunction)Terms_type, METH_VARARGS, "type(name) or type(None, arg, ret) -> a type id of the form store"},
    {"info", (PyCFunction)Terms_info, METH_O, "info(id) -> (kind, a, b, args), a var's or const's a its name"},
    {"term", (PyCFunction)Terms_term, METH_VARARGS,
     "term(kind, a, b=-1, args=()) -> form id (kinds: var, const, lam, exists, app, and, or, not = 0..7; a var or "
     "const: its name and type id; lam, exists: variable and body ids; app: function id and args; not: operand)"},
    {"type_info", (PyCFunction)Terms_type_info, METH_O, "type_info(id) -> (name, -1, -1) or (None, arg, ret)"},
    {"type_of", (PyCFunction)Terms_type_of, METH_O, "type_of(id) -> type id, -1 if ill-typed"},
    {"step", (PyCFunction)Terms_step, METH_VARARGS,
     "step(op, f, x) -> the canonical form of f(x) (op 0) or of λv.f(x(v)) (op 1): an id, -1 if the types do not "
     "fit, -2 where the Python code is needed"},
    {"repr", (PyCFunction)Terms_repr, METH_O, "repr(id) -> the form's Python repr (reduce.sort_key)"},
    {"size", (PyCFunction)Terms_len, METH_NOARGS, "the number of forms in the form store"},
    {"clear", (PyCFunction)Core_clear, METH_NOARGS, "Forget the memoised combinators and steps."},
    {"memo_sizes", (PyCFunction)Core_sizeof_memos, METH_NOARGS, "(rules, steps) memoised."},
    {NULL, NULL, 0, NULL}};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "gal_ppl.ccg._chart_core.Core",
    .tp_basicsize = sizeof(Core),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The compiled chart's memos (combinators by category ids, steps by form ids) and its form store.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Core_init,
    .tp_dealloc = (destructor)Core_dealloc,
    .tp_methods = Core_methods,
};

static struct PyModuleDef moddef = {PyModuleDef_HEAD_INIT, "_chart_core",
                                    "The compiled core of the CKY chart (see gal_ppl.ccg.chart_core).", -1, NULL};

PyMODINIT_FUNC PyInit__chart_core(void) {
    if (PyType_Ready(&CoreType) < 0 || PyType_Ready(&ChartResultType) < 0) return NULL;
    PyObject *m = PyModule_Create(&moddef);
    if (!m) return NULL;
    Py_INCREF(&CoreType);
    if (PyModule_AddObject(m, "Core", (PyObject *)&CoreType) < 0) {
        Py_DECREF(&CoreType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
